# Balance: standing still in the reset pose for a minute under the WholeBodyController
# (the drift check of the balance layer: pelvis drift < 1 cm over 60 s).
name: wbc_stand
description: the reset pose held for 60 s through the WholeBodyController (pelvis drift check).
duration_s: 60.0
camera: {enabled: false}
controller: {kind: wbc, script: hold}

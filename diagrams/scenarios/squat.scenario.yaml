# Balance: the pelvis goes down 25 cm over 3 s and back, through the WholeBodyController.
name: squat
description: scripted squat (pelvis -25 cm over 3 s and back) through FootStepCommander and WholeBodyController.
duration_s: 9.0
camera: {enabled: false}
controller: {kind: wbc, script: squat}

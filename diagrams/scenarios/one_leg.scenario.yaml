# Balance: the left foot command rises 10 cm, is held 10 s and lowered; the Foot Step
# Commander switches to right-leg support and back.
name: one_leg
description: left foot raised 10 cm for 10 s through FootStepCommander and WholeBodyController.
duration_s: 18.0
camera: {enabled: false}
controller: {kind: wbc, script: one_leg}

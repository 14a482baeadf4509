# Balance: both hands forward (about 0.4 m in front of the pelvis) carrying 16 kg (8 kg welded at each hand).
name: hold_load
description: arms forward holding 8 kg in each hand through the WholeBodyController (the COM moves back).
camera: {enabled: false}
controller: {kind: wbc, script: hold_load}
robot: {hand_payload_kg: {right: 8.0, left: 8.0}}
duration_s: 6.0

# Pose generation in closed loop: a scripted operator stream through TargetPoseGenerator ->
# OptPoseGenerator (sqp, 10 Hz) -> HighFreqPoseGenerator (30 Hz) -> FootStepCommander /
# WholeBodyController: both hands 30 cm forward and 40 cm down, then the left foot up
# 10 cm and back. Metrics: hand tracking error, pose-generator solve times, balance.
name: reach_and_step
description: hands 30 cm forward and 40 cm down, then the left foot up 10 cm and back, through OPG and HFPG.
duration_s: 15.0
camera: {enabled: false}
controller: {kind: pose, operator_script: reach_and_step}

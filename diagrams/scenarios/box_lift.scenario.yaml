# The box-lift scene: a 16 kg box with two handles on a low stand in front of the robot.
name: box_lift
description: 16 kg box with handles on a stand in front of the robot (the robot stands).
duration_s: 5.0
robot:
  # Look down at the workspace (the head pitch limit is 40 deg).
  initial_joint_positions: {HEAD_JOINT1: 0.69}
objects:
  - kind: box
    # Box center: on the 0.40 m stand (stand top + 0.151 m).
    xyz: [0.45, 0.0, 0.551]
    xyz_range: [0.03, 0.03, 0.0]
    yaw_range_deg: 5.0
controller:
  # The box lift's OPG settings (the paper tunes the OPG's weights per task). The hooks go
  # 0.62 m above the floor, 0.45 m ahead: with the OPG's defaults its torque-minimizing
  # posture crouches on the knees (pelvis 0.85 m, knees at 80 deg and 0.25 m forward: 4 cm
  # into the stand's top and the box, whose front is 0.20-0.26 m ahead) with the COM at
  # the toe end of its centre-of-pressure margin (7.5 cm ahead of the sole centres). With
  # the knees at most 1.0 rad it bends at the hips and ankles instead (pelvis 0.90 m,
  # knees 0.09-0.11 m forward, clear); with the COM weight at 30 / m the COM stays over
  # the feet (1.5 cm ahead of the sole centres), as the paper's OPG keeps it, and the
  # WBC moves it back for the load it measures at the wrists.
  opg_com_weight: 30.0
  opg_joint_limits: {RLEG_JOINT3: [0.25, 1.0], LLEG_JOINT3: [0.25, 1.0]}
task: box_lift
# wbil train on these demonstrations holds the command inputs with the observations in
# half of the state-held windows (docs/learning.md, "The box's hooks": training seed 0
# stopped under the bars, 9 / 20 -> 20 / 20).
training: {command_hold: 0.5}
# An autonomous run (wbil eval) lasts as long as a demonstration and its settling
# (the 45 scripted demonstrations of seeds 0-44 end at 17.5-22.6 s).
teleop: {autonomy_duration_s: 24.0}

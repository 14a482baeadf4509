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
task: box_lift

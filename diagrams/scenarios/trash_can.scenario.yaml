# The pedal-bin scene: the pedal points at the robot, in front of its left foot.
name: trash_can
description: pedal trash can in front of the left foot (the robot stands).
duration_s: 5.0
robot:
  # Look down at the workspace (the head pitch limit is 40 deg).
  initial_joint_positions: {HEAD_JOINT1: 0.69}
objects:
  - kind: trash_can
    # Footprint center of the can; its pedal sticks out toward -x.
    xyz: [0.55, 0.1, 0.0]
    xyz_range: [0.03, 0.02, 0.0]
    yaw_range_deg: 5.0
task: trash_can
# The pelvis kept near upright (the OPG's default weight, 1/rad, let torque minimization
# roll, pitch and yaw it by 0.3 rad on one leg, and the scripted runs of seeds 24 and 43
# fell; docs/teleop.md "Trash can: the pelvis orientation weight").
controller: {opg_root_orientation_weight: 20.0}
# wbil train on these demonstrations holds the command inputs with the observations
# (docs/learning.md, "The trash can's stalls": 0 / 20 -> 20 / 20).
training: {command_hold: 1.0}
# An autonomous run (wbil eval) lasts as long as a demonstration and its settling.
teleop: {autonomy_duration_s: 19.0}

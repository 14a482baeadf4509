# The cloth scene: a table with a cube on it, covered by a cloth of rigid plates.
name: cloth_wide
description: the cloth scene with its layouts drawn over a wider range (for collecting demonstrations).
duration_s: 5.0
plant:
  time_step: 0.001
  discrete_contact_approximation: sap
  contact_model: point
robot:
  # Look down at the workspace (the head pitch limit is 40 deg).
  initial_joint_positions: {HEAD_JOINT1: 0.69}
objects:
  - kind: cloth
    # Table footprint center on the floor.
    xyz: [0.55, 0.0, 0.0]
    # Demonstrations over a wider range than the cloth's test layouts (+-2 / +-3 cm):
    # the layout's share of the image then stands out of the training noise.
    xyz_range: [0.035, 0.05, 0.0]
    # grasp_hand: the hand welded to the grasp tab while it grasps (diagrams/grasp.py).
    options: {cloth: plates, grid: "6", grasp_hand: right}
task: cloth
# The HFPG solves the arms from the OPG's pelvis here: the hand then gives with the base
# when the cloth snags on the cube. Held at its world target (the default, "balance"),
# the hand pulled a snagged cloth with up to 950 N (seed 1), the balance controller
# leaned back against it to its 12 cm limit, and when the cloth slipped free the robot
# fell backward (seeds 1 and 3 of 0-5).
# The pelvis kept near upright, as the trash can's (the OPG's default weight, 1/rad, let
# torque minimization pitch it back 0.97 rad while the hand carried the cloth up and
# aside from a near table, and seed 32 fell; docs/teleop.md "The HFPG's keep-out"). The
# cloth scenario keeps the default: there 20 cost seed 8 its grasp.
controller: {hfpg_arms_pelvis: opg, opg_root_orientation_weight: 20.0}
# An autonomous run (wbil eval) lasts as long as the slowest of the recorded
# demonstrations and a little more (measured on cloth.scenario.yaml's layouts, seeds 0-34
# with the 2 s hover before the close: 19.3-25.5 s; not measured on these wider ones).
teleop: {autonomy_duration_s: 27.0}

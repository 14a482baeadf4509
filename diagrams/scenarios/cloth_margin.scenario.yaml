# The cloth scene: a table with a cube on it, covered by a cloth of rigid plates.
name: cloth_margin
description: the cloth scene with its layouts over 1.3 times the test range (for collecting demonstrations).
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
    # 1.3 times the cloth's test layouts (+-2 / +-3 cm), so that the test range's corners lie
    # inside the demonstrations' (collect these with wbil collect --spread beside cloth's own:
    # wbil collect --task cloth_margin --episodes 12 --out DIR --seed 2000 --spread 500 after
    # the cloth's 35 gave 11 / 12, no fall; with them training seeds 0, 1 and 2 did 19, 18 and
    # 16 / 20 on the test layouts, 53 / 60, no better than the cloth's recipe on its 34,
    # docs/learning.md "Demonstrations over a margin around the test range").
    xyz_range: [0.026, 0.039, 0.0]
    # grasp_hand: the hand welded to the grasp tab while it grasps (diagrams/grasp.py).
    options: {cloth: plates, grid: "6", grasp_hand: right}
task: cloth
# The HFPG solves the arms from the OPG's pelvis here: the hand then gives with the base
# when the cloth snags on the cube. Held at its world target (the default, "balance"),
# the hand pulled a snagged cloth with up to 950 N (seed 1), the balance controller
# leaned back against it to its 12 cm limit, and when the cloth slipped free the robot
# fell backward (seeds 1 and 3 of 0-5).
# The OPG's root orientation weight stays the default here: cloth_wide's 20 (its seed 32
# fell without it) cost seed 8 of 0-19 its grasp, 18 / 20 (docs/teleop.md "The HFPG's
# keep-out").
controller: {hfpg_arms_pelvis: opg}
# An autonomous run (wbil eval) lasts as long as the slowest of the recorded
# demonstrations (seeds 0-34 with the 2 s hover before the close: 19.3-25.5 s; 18.9-24.5 s
# with the 1 s hover before) and a little more.
teleop: {autonomy_duration_s: 27.0}
# wbil train on these demonstrations: the image latent's first two numbers learn the
# cube's place on the layout, and the finger commands are held with the observations so
# that the close is timed from memory while the reach still reads the body's commands
# (docs/learning.md, "The cloth's recipe in its scenario": training seeds 0, 1 and 2 on
# 34 demonstrations 20, 15 and 14 / 20; on 34 demonstrations with the 2 s hover, "A 2 s
# hover in the cloth demonstrator": 14, 19 and 20 / 20; 8 networks instead of 4: 18, 15
# and 19 / 20, "An ensemble of 8 on the cloth"; on 44 demonstrations: 16, 17 and 19 / 20,
# "The 44 demonstrations over three training seeds").
# The hold at the demonstrator's stops (hands_and_stops) removed the stall after the grasp on seeds 1 and 2 but missed the
# reach on seed 0 ("The cloth's pull"); the hold at the grasp's stop only
# (hands_and_grasp_stops) did 14, 9, 17 / 20, its pull early on seed 1 ("The cloth's
# pull after the grasp"). Neither is the default. The grasp offset in the latent
# (layout_latent_target: place_and_grasp_offset) did 16, 16, 9 / 20 ("The cloth's tab
# seen from the hand"). The autoencoder also trained on a policy's own runs
# (wbil train --autoencoder-data) did 9 / 20 with a fall on seed 1 ("The cloth's place seen
# on the policy's own runs"); on 300 more layouts rendered by wbil sweep (right arm moved
# by up to 6 deg), 17 and 12 / 20 on seeds 0 and 1 ("The layout readout on unseen
# layouts"). The onset weight (onset_weight: 5, every stop's onset)
# removed the stall on seed 2 and put the close on a clock: 9 / 20 ("The onset weight").
# The grasp clock (grasp_clock_s: 2 s; per hand the time since its finger command
# closed, in s) gives the network an input that moves after the close, where the
# caught tab changes nothing it sees: the stall after the grasp is gone. On the 45
# demonstrations with the margin training seeds 0, 1 and 2 did 20, 19 and 18 / 20,
# 57 / 60 (without it 19, 18 and 16; "The grasp clock").
training: {command_hold: 1.0, command_hold_joints: hands, layout_latent_weight: 0.05, grasp_clock_s: 2.0}

# The press limit of the WholeBodyController: the right hand is commanded 8 cm into the top
# of a fixed table in front (the scripted joint command press_table) and back.
# controller.hand_press_limit_n (N) is the most a hand may press down (.inf: no limit;
# then the hand presses with the table's contact stiffness and throws the robot off its feet).
name: hand_press
description: the right hand pressed 8 cm into a table top and back through the WholeBodyController (its press limit).
duration_s: 10.0
camera: {enabled: false}
objects:
  - kind: table
    xyz: [0.55, 0.0, 0.0]
controller: {kind: wbc, script: press_table, hand_press_limit_n: 150.0}

# The default scenario: the robot stands in its reset pose on flat ground.
name: stand
description: JAXON-like robot standing in the reset pose under the standing controller.
duration_s: 10.0
plant:
  time_step: 0.001
  discrete_contact_approximation: sap
  contact_model: point
camera:
  enabled: true

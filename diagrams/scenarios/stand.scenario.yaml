# The default scenario: the robot stands in its reset pose on flat ground.
name: stand
description: JAXON-like robot standing in the reset pose under the standing controller.
duration_s: 10.0
plant:
  time_step: 0.001
  discrete_contact_approximation: sap
  contact_model: point
  # The standing controller reads no force sensors, so the plant need not sample
  # its reaction forces and accelerations every step (they are computed on demand).
  use_sampled_output_ports: false
camera:
  # Nothing to look at here; the task scenarios turn the head camera on (10 Hz).
  enabled: false

# Balance: a 30 N s push at the pelvis from behind while standing under the WholeBodyController.
name: push
description: 300 N for 0.1 s at the pelvis (30 N s, forward) while the WholeBodyController balances.
duration_s: 4.0
camera: {enabled: false}
controller: {kind: wbc, script: hold}
pushes:
  - {start_s: 1.0, duration_s: 0.1, force: [300.0, 0.0, 0.0]}

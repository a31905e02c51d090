# @package _global_
# Six axes (issue 17, docs/six_axes.md): the off-centre bar and the wrist reorientation while carrying (+-25 deg about base x and y, conf/scenario/reorient.yaml) with the rotational admittance and no torque compensation.
defaults:
  - /scenario: [offcentre, reorient]
k: 300.0
compensation: true
estimator:
  mode: gated
rot:
  mode: admittance
  k: 20.0
  torque_compensation: false

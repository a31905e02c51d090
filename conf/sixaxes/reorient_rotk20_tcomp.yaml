# @package _global_
# Six axes (issue 17, docs/six_axes.md): the off-centre bar, the wrist reorientation that makes all three components of its centre of mass observable, the rotational admittance and the torque compensation.
defaults:
  - /scenario: [offcentre, reorient]
k: 300.0
compensation: true
estimator:
  mode: gated
rot:
  mode: admittance
  k: 20.0
  torque_compensation: true

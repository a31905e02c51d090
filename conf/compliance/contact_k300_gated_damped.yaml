# @package _global_
# Compliance study (docs/compliance.md): the contact scenario at K = 300 N/m, compensation with the gated estimator, and the contact admittance (admitsim/core/contact.py: the damping raised while the empty gripper touches something).
defaults:
  - /scenario: contact
k: 300.0
compensation: true
estimator:
  mode: gated
contact:
  enabled: true

# @package _global_
# Compliance study (docs/compliance.md): the contact scenario at K = 300 N/m, compensation with the gated estimator.
defaults:
  - /scenario: contact
k: 300.0
compensation: true
estimator:
  mode: gated

# @package _global_
# Compliance study (docs/compliance.md): the push scenario at K = 300 N/m, compensation with the latched estimator.
defaults:
  - /scenario: push
k: 300.0
compensation: true
estimator:
  mode: latched

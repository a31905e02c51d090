# @package _global_
# Compliance study (docs/compliance.md): the push scenario at K = 2500 N/m without compensation (experiment 2's setting).
defaults:
  - /scenario: push
k: 2500.0
compensation: false

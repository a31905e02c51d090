# @package _global_
# Compliance study (docs/compliance.md): the push scenario at K = 300 N/m without compensation (experiment 4's setting).
defaults:
  - /scenario: push
k: 300.0
compensation: false

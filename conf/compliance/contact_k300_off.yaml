# @package _global_
# Compliance study (docs/compliance.md): the contact scenario at K = 300 N/m without compensation (experiment 4's setting).
defaults:
  - /scenario: contact
k: 300.0
compensation: false

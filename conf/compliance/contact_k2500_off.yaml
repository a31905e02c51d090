# @package _global_
# Compliance study (docs/compliance.md): the contact scenario at K = 2500 N/m without compensation (experiment 2's setting).
defaults:
  - /scenario: contact
k: 2500.0
compensation: false

# @package _global_
# The push scenario (docs/compliance.md): the paper's task, holding waypoint 4 (the lift) for
# 13 s once reached while conf/disturbance/hold_pushes.yaml pushes the payload (its last push
# ends 12.5 s after the lift, and its return is read 1 s later). An arm that never reaches
# waypoint 4 (a sagging one) is still pushed: the pushes are timed from the lift; its timeout
# is 16 s so that it sees all three.
defaults:
  - override /disturbance: hold_pushes
task:
  dwell_s: [0.0, 0.0, 0.0, 13.0, 0.0, 0.0]
  timeout_s: 16.0

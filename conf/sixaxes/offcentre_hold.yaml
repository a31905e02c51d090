# @package _global_
# Six axes (issue 17, docs/six_axes.md): the off-centre 1.5 kg bar (centre of mass 0.1 m from the grasp) under the paper's controller: K = 300, compensation on, the orientation held by the paper's proportional hold.
defaults:
  - /scenario: offcentre
k: 300.0
# A 3 s dwell at the lift waypoint (4): the sags are measured at rest (the window of sag_mm
# ends settle_s = 3 s after the lift), and the estimates of the mass and of the centre of
# mass have the time they need before the arm moves on to the shelf.
task:
  dwell_s: [0.0, 0.0, 0.0, 3.0, 0.0, 0.0]
compensation: true

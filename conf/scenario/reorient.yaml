# @package _global_
# The reorient scenario (issue 17): the paper's task with a wrist reorientation while carrying,
# so that the payload's centre of mass is observable (admitsim/core/com_estimator.py). Upright
# the weight acts along the tool axis and the torque leaves the centre of mass's depth below
# the TCP unknown; tilts of 25° about base x and y turn gravity in the tool frame and make all
# three components observable (upright and the four tilts: condition 6.5).
#
# After the lift (waypoint 4) the arm holds the lift point upright, then visits four points
# 20-40 mm around it over the bin, tilted +25° about base x, +25° about base y, -25° about x
# and -25° about y, holding each for 1.5 s, and comes back upright on the lift point before it
# goes on to the shelf and the release, as in the paper. The points keep clear of the shelf
# (front edge x = 0.64 m, board top z = 0.185 m) with the off-centre bar, which reaches
# 0.225 m along +x from the TCP: the tilt that lowers its far end (+25° about y, by 95 mm) is
# made furthest back (TCP x = 0.36 m: the end at x = 0.58 m, z = 0.10 m, over the bin), the
# one that raises it at x = 0.40 m. The wrist turns about the TCP; with task.reference=ruckig
# it turns along each move (no segment is a pure rotation), with the step reference at once.
# Orientations are rotation vectors (rad) about base axes relative to the start orientation
# (tool down); null is the start orientation. 25° = 0.4363 rad.
# Combine with the off-centre payload: python run.py exp=3 +scenario=[offcentre,reorient]
task:
  waypoints:
    - [0.40, -0.15, 0.25]   # 1 start above the bin
    - [0.40, -0.15, 0.12]   # 2 pre-grasp above the payload
    - [0.40, -0.15, 0.025]  # 3 grasp: close the gripper
    - [0.40, -0.15, 0.22]   # 4 lift: upright
    - [0.38, -0.11, 0.22]   # 5 +25° about base x
    - [0.36, -0.15, 0.22]   # 6 +25° about base y (the bar's far end down)
    - [0.38, -0.19, 0.22]   # 7 -25° about base x
    - [0.40, -0.13, 0.22]   # 8 -25° about base y (the bar's far end up)
    - [0.40, -0.15, 0.22]   # 9 back on the lift point, upright
    - [0.58, -0.15, 0.22]   # 10 in front of the shelf opening
    - [0.72, -0.15, 0.22]   # 11 place on the shelf board: open the gripper
  orientations:
    - null
    - null
    - null
    - null
    - [0.4363, 0.0, 0.0]
    - [0.0, 0.4363, 0.0]
    - [-0.4363, 0.0, 0.0]
    - [0.0, -0.4363, 0.0]
    - null
    - null
    - null
  grasp_waypoint: 3
  release_waypoint: 11
  # Hold the lift upright, each tilt and the return upright for 1.5 s each: settled samples at
  # each orientation for the estimator, and the wrist upright again before the bar passes
  # 10 mm over the shelf board's front edge on the way to the release (measured in PyBullet
  # with the paper's hold, orientation_gain 2 1/s: 3.8° of the 25° step back are left after
  # 0.5 s, 0.5° after 1.5 s).
  dwell_s: [0.0, 0.0, 0.0, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 0.0, 0.0]

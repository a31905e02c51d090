# @package _global_
# The contact scenario (docs/compliance.md): before the grasp, the empty gripper is sent 20 mm
# below the table top beside the bin, and pressed there for 3 s (waypoint 3, a contact
# waypoint: held for its dwell, never reached). The fingertips are 20 mm below the TCP
# (admitsim.robots.ur5e.GRIPPER: pads end 0.22 m from the flange, TCP at 0.20 m) and the table
# top is z = 0, so the TCP's waypoint is z = 0. An admittance arm presses with K x 0.02 m.
# Then the paper's task: pre-grasp, grasp, lift, shelf, place.
task:
  waypoints:
    - [0.40, -0.15, 0.25]   # 1 start above the bin
    - [0.40, 0.10, 0.12]    # 2 above a free spot of the table, beside the bin
    - [0.40, 0.10, 0.022]   # 3 the fingertips 2 mm above the table top: settle there
    - [0.40, 0.10, 0.0]     # 4 contact: the fingertips 20 mm below the table top
    - [0.40, 0.10, 0.12]    # 5 back up
    - [0.40, -0.15, 0.12]   # 6 pre-grasp above the payload
    - [0.40, -0.15, 0.025]  # 7 grasp: close the gripper
    - [0.40, -0.15, 0.22]   # 8 lift
    - [0.58, -0.15, 0.22]   # 9 in front of the shelf opening
    - [0.72, -0.15, 0.22]   # 10 place on the shelf board: open the gripper
  grasp_waypoint: 7
  release_waypoint: 10
  contact_waypoints: [4]
  dwell_s: [0.0, 0.0, 0.5, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

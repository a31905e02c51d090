# Three pushes on the payload's centre of mass while the arm holds waypoint 4 (the lift), timed
# from the tick waypoint 4 becomes the reference: 10 N down, 20 N up, 10 N along +x, 2 s each,
# 1.5 s apart. They begin 3.5 s after the lift, after the sag window (settle_s = 3 s). Hold the
# waypoint long enough with task.dwell_s (the push scenario does: conf/scenario/push.yaml).
# Each entry takes the keys of push.* (admitsim.disturbances.PushConf).
pushes:
  - {force_N: [0.0, 0.0, -10.0], body: payload, profile: step, after_waypoint: 4, delay_s: 3.5, duration_s: 2.0}
  - {force_N: [0.0, 0.0, 20.0], body: payload, profile: step, after_waypoint: 4, delay_s: 7.0, duration_s: 2.0}
  - {force_N: [10.0, 0.0, 0.0], body: payload, profile: step, after_waypoint: 4, delay_s: 10.5, duration_s: 2.0}

# @package _global_
# The off-centre payload (issue 17): python run.py exp=3 +scenario=offcentre
# A scene preset, for the simulated backends (pybullet, mujoco) and the virtual UR
# (python -m admitsim.virtual_ur +scenario=offcentre); an RTDE client has no scene keys.
# A 1.5 kg uniform bar held at one end, its centre of mass 0.1 m from the grasp centre along
# the tool x (= the base x in the task's tool-down pose, pointing toward the shelf): 0.25 m
# long (2 x 0.1 m plus the 0.05 m grasped end, 0.025 m of it behind the grasp centre), 0.05 m
# square (admitsim/config.py, PayloadConf). Its weight twists the wrist by 0.1 m x 1.5 kg x g
# = 1.47 N·m about the base y.
# The paper's six waypoints stay as they are; the scene makes room for the bar:
# - the bin (0.2 m inside) cannot hold a 0.25 m bar: it is 0.30 m long along x and centred
#   0.1 m further out (inner x 0.35..0.65 m), so the bar (x 0.375..0.625 m under the grasp
#   waypoint at x = 0.40) rests 25 mm from either wall. The far wall stays under the shelf
#   board's front edge (its top 0.04 m, the board's underside 0.165 m): nothing touches.
# - at the release waypoint (TCP x = 0.72 m) the bar reaches x = 0.945 m, beyond the board's
#   back edge (0.84 m): the board is 0.32 m deep (to 0.96 m), so the released bar lies on it.
#   Pointing the bar back toward the robot (x < 0) would leave its centre of mass in front of
#   the board's edge at the release (x = 0.62 m < 0.64 m): it would tip off the shelf.
# The bar enters the slot over the board's front edge already on the way from waypoint 4 to 5
# (its front end passes x = 0.64 m at z = 0.195 m, 10 mm above the board), so a sagging arm
# strikes the shelf earlier than with the cube.
payload:
  mass: 1.5
  shape: bar
  com_offset_m: [0.10, 0.0, 0.0]
backend:
  scene:
    bin_center: [0.50, -0.15]
    bin_size: [0.30, 0.20, 0.04]
    shelf_depth: 0.32

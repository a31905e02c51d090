"""The sequencer's orientation reference (task.orientations, Reference.rot0) and its keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from admitsim.cli import compose
from admitsim.config import ConfigError, validate
from admitsim.core.reference import RuckigReference
from admitsim.core.sequencer import Phase, TaskConf, WaypointSequencer
from admitsim.frames import matrix_to_rotvec, rotvec_to_matrix
from admitsim.params import ParamError

DEG = math.pi / 180.0
TOOL_DOWN = [math.pi, 0.0, 0.0]  # the task's start orientation (admitsim.robots.ur5e)
WPS = [[0, 0, 0.3], [0, 0, 0.1], [0, 0, 0.02], [0, 0, 0.2], [0.2, 0, 0.2], [0.3, 0, 0.2]]
TILT = [25 * DEG, 0.0, 0.0]  # 25° about base x
ORI = [None, None, None, TILT, None, None]


def make(**kw) -> WaypointSequencer:
    args = {"epsilon": 0.0035, "timeout_s": 2.0, "grasp_waypoint": 3, "release_waypoint": 6,
            "gripper_wait_s": 0.5}
    args.update(kw)
    return WaypointSequencer(WPS, **args)


def walk(seq, rot=TOOL_DOWN, t_end=20.0, dt=0.002):
    """A TCP that sits on each target waypoint at ``rot``: (t, index, phase, gripper, rot0)
    per tick."""
    t, log = 0.0, []
    while not seq.finished and t < t_end:
        pose = list(seq.waypoints[seq.index]) + list(rot)
        ref = seq.update(t, pose)
        log.append((round(t, 3), ref.index, ref.phase, ref.gripper,
                    None if ref.rot0 is None else list(ref.rot0)))
        t += dt
    return log


def angle_between(rv_a, rv_b) -> float:
    """The angle of the rotation between two orientations (rotation vectors), rad."""
    d = rotvec_to_matrix(rv_a) @ rotvec_to_matrix(rv_b).T
    return float(np.linalg.norm(matrix_to_rotvec(d)))


def test_no_orientations_by_default_and_the_paper_sequence_is_unchanged():
    """The default task has no orientations: rot0 is None on every tick, and the sequence of
    waypoints, phases and gripper events is the paper's, tick for tick, whether the TCP's
    position or its whole pose is passed; all-null orientations change none of it either."""
    assert TaskConf().orientations is None and TaskConf().orientation_epsilon is None
    seq = WaypointSequencer.from_conf(TaskConf())
    assert seq.ref.rot0 is None
    plain = make()
    base = []
    t = 0.0
    while not plain.finished and t < 20:
        r = plain.update(t, plain.waypoints[plain.index])
        base.append((round(t, 3), r.index, r.phase, r.gripper, r.rot0))
        t += 0.002
    assert plain.phase == Phase.DONE
    assert walk(make()) == base
    nulls = walk(make(orientations=[None] * 6))
    assert [e[:4] for e in nulls] == [e[:4] for e in base]
    assert all(angle_between(e[4], TOOL_DOWN) < 1e-9 for e in nulls)


def test_step_reference_steps_the_orientation_with_the_waypoint():
    """With the step reference, rot0 is the start orientation until the reference steps to
    waypoint 4, then that waypoint's: the tool-down start turned 25° about base x, whose tool
    axis (tool z) leans toward +y: (0, sin 25°, -cos 25°). Back at the start orientation for
    waypoint 5."""
    log = walk(make(orientations=ORI))
    by_index = {}
    for _, i, _, _, rot0 in log:
        by_index.setdefault(i, []).append(rot0)
    assert sorted(by_index) == [1, 2, 3, 4, 5]  # waypoint 1 is reached on the first tick
    for i in (1, 2, 4, 5):
        assert all(angle_between(r, TOOL_DOWN) < 1e-9 for r in by_index[i])
    tilted = by_index[3]
    assert all(np.allclose(r, tilted[0]) for r in tilted)
    tool_z = rotvec_to_matrix(tilted[0])[:, 2]
    assert np.allclose(tool_z, [0.0, math.sin(25 * DEG), -math.cos(25 * DEG)], atol=1e-12)
    assert angle_between(tilted[0], TOOL_DOWN) == pytest.approx(25 * DEG, abs=1e-12)


def test_rotations_are_about_base_axes_relative_to_the_start():
    """The same relative orientation from another start orientation: R(Δ) R_start, through
    the TCP (the position reference is untouched), and rot0 is that in the base frame."""
    start = [0.0, math.pi / 2, 0.0]
    seq = make(orientations=ORI, gripper_wait_s=0.0)
    seq.reset(0.0, rot_start=start)
    while seq.index < 3:
        ref = seq.update(0.0, list(seq.waypoints[seq.index]) + start)
    expected = rotvec_to_matrix(TILT) @ rotvec_to_matrix(start)
    assert np.allclose(rotvec_to_matrix(ref.rot0), expected, atol=1e-12)
    assert ref.p0 == WPS[3]


def test_start_orientation_is_learned_from_the_first_pose():
    """Without rot_start, the first update's pose gives the start orientation; with only a
    position, rot0 stays None (nothing is known to turn from)."""
    seq = make(orientations=ORI)
    assert seq.update(0.0, WPS[0]).rot0 is None
    ref = seq.update(0.002, WPS[0] + [0.1, -0.2, 0.3])
    assert angle_between(ref.rot0, [0.1, -0.2, 0.3]) < 1e-12


def test_generated_reference_turns_along_the_segment():
    """With the ruckig reference, rot0 turns by a slerp on the path length's time law: at each
    tick the angle from the start is 25° times the share of the 0.195 m lift covered
    (half-way: 12.5°), about the same axis, and it arrives with p0."""
    seq = make(orientations=ORI, gripper_wait_s=0.0,
               reference=RuckigReference(0.25, 1.0, 10.0))
    seq.reset(0.0, p_start=WPS[0], rot_start=TOOL_DOWN)
    t, samples = 0.0, []
    while seq.index <= 3 and t < 10:
        # The TCP follows the reference (a tick late), so each waypoint is reached on arrival.
        ref = seq.update(t, list(seq.ref.p0) + TOOL_DOWN)
        if ref.index == 3:
            share = (ref.p0[2] - WPS[2][2]) / (WPS[3][2] - WPS[2][2])
            samples.append((share, angle_between(ref.rot0, TOOL_DOWN)))
        t += 0.002
    shares = np.array([s[0] for s in samples])
    angles = np.array([s[1] for s in samples])
    assert len(samples) > 100 and shares[0] < 0.01 and shares[-1] == pytest.approx(1.0)
    assert np.allclose(angles, 25 * DEG * shares, atol=1e-9)
    assert np.all(np.diff(angles) >= -1e-12)
    mid = int(np.argmin(np.abs(shares - 0.5)))
    assert angles[mid] == pytest.approx(12.5 * DEG, abs=0.2 * DEG)
    # On to waypoint 5: its segment starts from the tilt, exactly where the last one ended.
    final = rotvec_to_matrix(TILT) @ rotvec_to_matrix(TOOL_DOWN)
    assert seq.index == 4
    assert np.allclose(rotvec_to_matrix(seq.ref.rot0), final, atol=1e-12)


def test_orientation_epsilon_gates_reaching():
    """By default a waypoint is reached on position alone, the tool 10° off its orientation;
    with orientation_epsilon = 5° it is not, until the tool turns within 5°."""
    off = list(matrix_to_rotvec(rotvec_to_matrix([10 * DEG, 0, 0])
                                @ rotvec_to_matrix(TOOL_DOWN)))
    loose = make(orientations=ORI)
    loose.reset(0.0, rot_start=TOOL_DOWN)
    loose.update(0.0, WPS[0] + off)
    assert loose.index == 1
    strict = make(orientations=ORI, orientation_epsilon=5 * DEG)
    strict.reset(0.0, rot_start=TOOL_DOWN)
    strict.update(0.0, WPS[0] + off)
    assert strict.index == 0
    assert strict.orientation_error_rad == pytest.approx(10 * DEG, abs=1e-9)
    strict.update(0.002, WPS[0] + TOOL_DOWN)
    assert strict.index == 1
    with pytest.raises(ValueError, match="orientation"):
        strict.update(0.004, WPS[1])  # a position only: the gate cannot be checked


def test_reorient_preset_composes_and_each_tilt_is_25_degrees():
    """+scenario=reorient: one orientation per waypoint, four 25° tilts about base x and y
    between the grasp (3) and the release (11), upright again from waypoint 9 on."""
    task = validate(compose(["exp=3", "+scenario=reorient"])).task
    assert len(task.orientations) == len(task.waypoints) == 11
    assert (task.grasp_waypoint, task.release_waypoint) == (3, 11)
    tilts = [i + 1 for i, o in enumerate(task.orientations) if o is not None]
    assert tilts == [5, 6, 7, 8]
    for i in tilts:
        assert np.linalg.norm(task.orientations[i - 1]) == pytest.approx(25 * DEG, abs=1e-4)
    assert all(task.orientations[i] is None for i in range(8, 11))


@pytest.mark.parametrize("overrides,key,allowed", [
    (["task.orientations=[null,null]"], "task.orientations=", "list of 6"),
    (["task.orientations=[null,null,null,[0.1,0.2],null,null]"], "task.orientations[3]=",
     "rotation vector"),
    (["task.orientations=[null,null,null,[0.1,abc,0],null,null]"], "task.orientations[3][1]",
     "finite number"),
    (["task.orientations=[null,null,null,[25,0,0],null,null]"], "task.orientations[3]=",
     "at most 60°"),
    (["task.orientation_epsilon=0.05"], "task.orientation_epsilon=0.05", "needs task.orientations"),
    (["task.orientations=[null,null,null,null,null,null]", "task.orientation_epsilon=0"],
     "task.orientation_epsilon=0", "0 < orientation_epsilon"),
])
def test_bad_orientations_are_one_line_naming_the_key(overrides, key, allowed):
    """Each bad orientation key is refused with one line naming the key and what is allowed."""
    with pytest.raises((ConfigError, ParamError)) as err:
        validate(compose(["exp=3"] + overrides))
    line = str(err.value)
    assert "\n" not in line and key in line and allowed in line, line


def test_a_turn_is_planned_within_its_angular_limits():
    """With angular limits (the controller's cap times the reference's fraction), a short move
    with a large turn (20 mm and 25°, as the reorient preset's tilts) takes the time the turn
    needs: rot0 turns at most at the angular speed limit (0.5 rad/s here), monotonically about
    one axis, and arrives with p0 (the path, slower than it could be, arrives with it). Without
    the limits the turn would follow the 20 mm path's share: 2.3 rad/s, over the 1 rad/s cap."""
    wps = [[0, 0, 0.2], [0.02, 0, 0.2]]
    gen = RuckigReference(0.25, 1.0, 10.0, 0.5, 1.0, 10.0)
    seq = WaypointSequencer(wps, epsilon=0.0035, timeout_s=20.0, grasp_waypoint=1,
                            release_waypoint=2, gripper_wait_s=0.0,
                            orientations=[None, TILT], reference=gen)
    seq.reset(0.0, p_start=wps[0], rot_start=TOOL_DOWN)
    t, dt, rots, p0 = 0.0, 0.002, [], []
    while seq.index < 1 and t < 5:
        ref = seq.update(t, list(seq.ref.p0) + TOOL_DOWN)
        t += dt
    start = t
    while t < start + 5:
        ref = seq.update(t, list(seq.ref.p0) + TOOL_DOWN)
        rots.append(list(ref.rot0))
        p0.append(list(ref.p0))
        t += dt
        if seq.generator.arrived:
            break
    angles = np.array([angle_between(r, TOOL_DOWN) for r in rots])
    rate = np.diff(angles) / dt
    assert rate.max() <= 0.5 * (1 + 1e-6), rate.max()
    assert np.all(rate >= -1e-9)
    assert gen.duration >= 25 * DEG / 0.5
    assert angles[-1] == pytest.approx(25 * DEG, abs=1e-9)
    assert p0[-1] == pytest.approx(wps[1], abs=1e-12)


def test_no_turn_plans_exactly_the_path_alone():
    """A segment without a turn (or a generator without angular limits) is the one-degree-of-
    freedom plan, to the last digit: the paper's presets with task.reference=ruckig do not
    change."""
    a = RuckigReference(0.25, 1.0, 10.0)
    b = RuckigReference(0.25, 1.0, 10.0, 0.5, 1.0, 10.0)
    for g in (a, b):
        g.reset(0.0, [0.4, -0.15, 0.025])
        g.start(0.0, [0.4, -0.15, 0.22])
    assert a.duration == b.duration and b.turn_fraction is None
    for ti in np.arange(0.0, a.duration, 0.01):
        a.sample(ti)
        b.sample(ti)
        assert a.p == b.p and a.v == b.v and a.a == b.a

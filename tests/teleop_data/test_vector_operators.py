"""Batched operator numerics against the per-operator code they replace, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_data.contract import TASKS
from teleop_data.operators import make_operator
from teleop_data.operators.base import _uniform
from teleop_data.robot import CONTROL_DT
from teleop_data.sim import SceneState, TeleopSim
from teleop_data.tasks import ObjectView
from teleop_data.transforms import norm_batch as norm
from teleop_data.transforms import quat_mul as quat_mul_one
from teleop_data.transforms import quat_mul_batch as quat_mul
from teleop_data.vector.operators import (
    BOUND_FIELDS,
    DriveState,
    OperatorBatch,
    correct,
    drive,
    drive_rows,
)
from teleop_data.vr_input import ButtonEdges


def test_quat_mul_and_norm_match_the_single_row_functions():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 500, 4))
    ref = np.stack([quat_mul_one(x, y) for x, y in zip(a, b, strict=True)])
    np.testing.assert_array_equal(quat_mul(a, b), ref)
    for d in (3, 4):
        v = rng.normal(size=(500, d)) * rng.choice([1e-4, 1.0, 30.0], size=(500, 1))
        np.testing.assert_array_equal(norm(v), [np.linalg.norm(x) for x in v])


def test_uniform_is_the_generators_uniform():
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    for lo, hi in ((0.004, 0.014), (-0.0015, 0.0015), (0.0, 0.0), (2.0, 7.5)):
        got = [_uniform(g1, lo, hi) for _ in range(2000)]
        assert got == [g2.uniform(lo, hi) for _ in range(2000)]


def _scene(t: float, plan_pos: np.ndarray, plan_quat: np.ndarray, base: SceneState) -> SceneState:
    """A stand-in scene whose hands lag 4 mm below the plan and whose objects ride on the right
    hand once it has moved, so the scripts engage, correct, grasp, carry and finish."""
    hand_pos = plan_pos + [0.0, 0.0, -0.004]
    poses = dict(base.objects.poses)
    for name in ("box", "rod"):
        if name in poses and t > 3.0:
            poses[name] = (hand_pos[1].copy(), poses[name][1])
    scalars = dict(base.objects.scalars)
    if "door_angle" in scalars:
        scalars["door_angle"] = min(max(t - 3.0, 0.0) * 0.2, 1.4)
    return SceneState(t, hand_pos, plan_quat.copy(), ObjectView(poses=poses, scalars=scalars))


@pytest.mark.parametrize("task", TASKS)
def test_batch_polls_the_frames_each_operator_polls(task):
    """Three operators of ``task`` with seeds 0..2, stepped by their own poll and by an
    OperatorBatch on the same scenes for 900 ticks: the same frame counts, button events and
    newest frames (device time, WebXR pose, grip, trigger) bit for bit."""
    sim = TeleopSim(task)
    sim.reset(np.random.default_rng(1))
    base = sim.scene_state()
    refs = [make_operator(task) for _ in range(3)]
    batch = OperatorBatch([make_operator(task) for _ in range(3)])
    edges = [ButtonEdges() for _ in range(3)]
    for k in range(3):
        refs[k].reset(base, np.random.default_rng(k))
        batch.ops[k].reset(base, np.random.default_rng(k))
        batch.bind(k)
    saw = {"frames": 0, "events": 0, "engaged": 0}
    for tick in range(1, 901):
        t = tick * CONTROL_DT
        scenes = [_scene(t, op.plan_pos, op.plan_quat, base) for op in refs]
        polled = batch.poll([0, 1, 2], [t] * 3, scenes)
        for k, op in enumerate(refs):
            frames = op.poll(t, scenes[k])
            assert polled.count[k] == len(frames), (tick, k)
            events = [b for f in frames for b in edges[k].update(f)]
            assert polled.events[k] == [{"A": "save", "B": "discard"}.get(b, b) for b in events]
            saw["events"] += len(events)
            if not frames:
                continue
            saw["frames"] += 1
            saw["engaged"] += int(frames[-1].right.grip > 0.5 or frames[-1].left.grip > 0.5)
            f = frames[-1]
            assert polled.device_time[k] == f.device_time
            for a, hand in enumerate(f.hands):
                np.testing.assert_array_equal(polled.pos[k, a], hand.position)
                np.testing.assert_array_equal(polled.quat[k, a], hand.orientation)
                assert (polled.grip[k, a], polled.trigger[k, a]) == (hand.grip, hand.trigger)
    assert saw["frames"] > 1500 and saw["engaged"] > 800
    assert saw["events"] >= 3  # every operator saved its episode


def _fresh_operator():
    sim = TeleopSim("pick_place")
    sim.reset(np.random.default_rng(1))
    op = make_operator("pick_place")
    op.reset(sim.scene_state(), np.random.default_rng(0))
    return op


def test_correct_matches_the_operator_loop_also_past_the_limit():
    rng = np.random.default_rng(3)
    op = _fresh_operator()
    m = 60
    corr = rng.normal(0.0, 0.04, (m, 2, 3))  # many beyond the 0.06 m limit
    active = rng.random((m, 2)) < 0.7
    planned, seen = rng.normal(0.3, 0.1, (2, m, 2, 3))
    dt = rng.choice([1 / 72, 1 / 80, 1 / 90], m)
    ref = corr.copy()
    op.record_plan = lambda: None
    for i in range(m):
        op.correction, op.dt = ref[i], dt[i]
        op._correcting, op.engaged_belief = active[i], np.ones(2, dtype=bool)
        op.correction_inputs = lambda i=i: (planned[i], seen[i])
        op._visual_correction()
    c = op.config
    got = correct(
        corr, active, planned, seen, np.full(m, c.correction_gain), dt,
        np.full(m, c.correction_limit_m),
    )  # fmt: skip
    np.testing.assert_array_equal(got, ref)
    assert (np.linalg.norm(ref, axis=2)[active] >= c.correction_limit_m - 1e-12).sum() > 10


def _random_drive_state(rng: np.random.Generator, m: int) -> DriveState:
    """M operators' drive inputs: random intended-pose changes on gripped and released arms,
    ~30 % of the arms unchanged since the last frame."""

    def unit(shape):
        q = rng.normal(size=(*shape, 4))
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    s = DriveState(
        rng.normal(0.3, 0.1, (m, 2, 3)), unit((m, 2)), rng.normal(0, 0.01, (m, 2, 3)),
        rng.normal(0.3, 0.1, (m, 2, 3)), unit((m, 2)), (rng.random((m, 2)) < 0.6) * 1.0,
        rng.normal(0.0, 0.3, (m, 2, 3)), unit((m, 2)),
    )  # fmt: skip
    same = rng.random((m, 2)) < 0.3
    s.sent_pos[same] = (s.plan_pos + s.correction)[same]
    s.sent_quat[same] = s.plan_quat[same]
    return s


def test_drive_matches_the_operator_loop():
    """Random intended-pose changes on gripped and released arms, some arms unchanged."""
    rng = np.random.default_rng(4)
    op = _fresh_operator()
    m = 60

    s = _random_drive_state(rng, m)
    ref = {k: getattr(s, k).copy() for k in ("sent_pos", "sent_quat", "ctrl_pos", "ctrl_quat")}
    for i in range(m):
        op.plan_pos, op.plan_quat, op.correction = s.plan_pos[i], s.plan_quat[i], s.correction[i]
        op.grip = s.grip[i]
        op._sent_pos, op._sent_quat = ref["sent_pos"][i], ref["sent_quat"][i]
        op.ctrl_pos, op.ctrl_quat = ref["ctrl_pos"][i], ref["ctrl_quat"][i]
        op._drive_controllers()
    out = drive(s)
    for k, v in ref.items():
        np.testing.assert_array_equal(getattr(out, k), v, err_msg=k)
    assert not np.array_equal(out.ctrl_pos, s.ctrl_pos)


def test_drive_rows_writes_what_drive_returns_into_the_rows():
    """drive_rows on M operators gathered from rows ``rows`` of N > M: those rows then hold
    drive's outputs bit for bit, the other rows stay as they were; run again with nothing
    changed since, it writes nothing."""
    rng = np.random.default_rng(5)
    m, n = 40, 64

    s = _random_drive_state(rng, m)
    rows = rng.permutation(n)[:m]
    names = ("sent_pos", "sent_quat", "ctrl_pos", "ctrl_quat")
    dest = DriveState(*(rng.normal(size=(n, *v.shape[1:])) for v in vars(s).values()))
    for k, v in vars(s).items():  # s is what the rows held (drive_rows' caller gathers it)
        getattr(dest, k)[rows] = v
    before = {k: getattr(dest, k).copy() for k in names}
    ref = drive(s)
    drive_rows(s, rows, dest)
    others = np.setdiff1d(np.arange(n), rows)
    for k in names:
        np.testing.assert_array_equal(getattr(dest, k)[rows], getattr(ref, k), err_msg=k)
        np.testing.assert_array_equal(getattr(dest, k)[others], before[k][others], err_msg=k)
    unchanged = DriveState(*(getattr(dest, k)[rows] for k in vars(s)))
    unchanged.plan_pos, unchanged.plan_quat = s.plan_pos, s.plan_quat
    unchanged.correction, unchanged.grip = s.correction, s.grip
    kept = {k: getattr(dest, k).copy() for k in names}
    drive_rows(unchanged, rows, dest)  # nothing changed since: nothing written
    for k in names:
        np.testing.assert_array_equal(getattr(dest, k), kept[k], err_msg=k)


def test_bound_rows_are_views_of_the_packed_arrays():
    """Every bound field is an (N, ...) view of the batch's packed rows with the field's shape
    and dtype, and an operator's attribute writes through to both after bind."""
    batch = OperatorBatch([_fresh_operator() for _ in range(3)])
    batch.bind(1)
    op = batch.ops[1]
    for name, shape, dtype in BOUND_FIELDS:
        rows = batch.rows[name]
        assert rows.shape == (3, *shape) and rows.dtype == np.dtype(dtype), name
        assert np.shares_memory(rows, batch._b if dtype is bool else batch._f), name
        attr = getattr(op, name)
        attr[...] = np.arange(attr.size).reshape(attr.shape) % 2 + 1
        np.testing.assert_array_equal(rows[1], attr)
        assert not rows[0].any() and not rows[2].any(), name

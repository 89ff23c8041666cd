"""Today's teleop tick against its golden traces (issue #24 item 2; docs/design.md § Golden traces).

Each case of :data:`golden_trace.CASES` (3 tasks × ``ik``, ``ik_dob``, ``policy:models/student``
× 0 and 30 N, seed 1000) is checked three ways:

- **per-episode loop** (what ``evaluate``, ``make-demos``, DAgger run): bit for bit, every
  field at every tick (SHA-256 of the whole episode), and the summary (ticks, success, first
  success tick, outcome);
- **record-session**: the MCAP file's messages, per topic, bit for bit (log times relative to
  the first tick: their anchor is the wall clock), and the decoded ``/teleop/tick`` equal to the
  loop's fields bit for bit;
- **batched env** (``G1TeleopVecEnv``, what PPO runs), at N = 1 and in every slot at N = 8, the
  controllers stepped per slot outside the env (:mod:`golden_batched`). The batched env runs
  ``ik``, ``ik_dob`` and the policy that way today; it has no controller of its own.

What the batched env reproduces today (measured on all 18 cases at N = 1 with 1 physics thread
and at N = 8 with 2, where the 8 slots are bit for bit one another; these tests, with the slow
ones, pass on all of them):

- ``ik_dob`` and the policy: joint state, torques and commands bit for bit, every tick.
- ``ik``: the same up to the tick the clutch engages (ticks 18–21), then apart by < 1e-10
  (worst: τ 8e-11 N·m, q 9e-13 rad, bimanual_insert). The batched palm quaternions come from a
  numpy ``mat2quat`` 1 ulp from MuJoCo's (``test_vec_env.HAND_POSE_TOL``); the clutch takes
  its reference from the palm pose at engagement, so its targets move by ~1e-17 and the IK's
  path leaves bit identity. ``ik_dob``'s and the policy's engagement ticks happen to round alike.
- pick_place's success: the batched detector (contact sensors, read in the step) fires one tick
  after the per-episode one (the contact list after the step) in 2 of its 6 cases, with the
  physics bit for bit; the ticks and outcome agree.
- ``observation.environment_state`` is only reported in float32.

So the batched checks state tolerances (:data:`BATCHED_ATOL`, each with its reason) and assert
bit identity where it holds. The golden traces themselves are what the one batched tick of
item 1 must reproduce bit for bit.

Thread counts: the traces are the same with ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` /
``MKL_NUM_THREADS`` 1 or unset and with 1 or 2 threads of the batched physics, on a loaded
machine (docs/design.md § Golden traces). The policy's int8 kernel is built with
``-march=native``; a machine whose policy rolls out another dtype skips those cases.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from golden_batched import batched_traces
from golden_trace import (
    CASES,
    FIELDS,
    FIXTURES,
    FLAG_FIELDS,
    MCAP_TICK_COLUMNS,
    Case,
    Trace,
    digests,
    first_difference,
    load_fixture,
    load_manifest,
    manifest_case,
    max_deviation,
    mcap_tick_digests,
    mcap_topic_digests,
    per_episode_trace,
    record_session_mcap,
)

RERECORD = (
    "if the change is meant to move the trace, re-record naming it: uv run --locked python "
    "tests/golden/record_golden.py --reason '<the change>'"
)
FAST_MCAP = ("door__ik_dob__30N",)
FAST_BATCHED = ("door__ik__0N", "door__ik_dob__30N", "door__policy-models-student__30N")
FAST_SLOTS = ("door__ik_dob__30N",)
"""The cases of the default run (a few seconds each); the others run only with ``GOLDEN_ALL=1``
(``GOLDEN_ALL=1 uv run --locked pytest tests/golden``: 49 more, ~6 min of CPU on the 2-core VM),
so that the whole grid does not double the suite's time; the default run covers each path."""
GOLDEN_ALL = os.environ.get("GOLDEN_ALL") == "1"
_WHOLE_GRID = (
    pytest.mark.slow,
    pytest.mark.skipif(not GOLDEN_ALL, reason="the whole golden grid: set GOLDEN_ALL=1"),
)

BATCHED_ATOL: dict[str, float] = {
    "t": 0.0,
    "q": 1e-9,  # rad: ik's path after engagement (measured ≤ 9e-13), see the module docstring
    "qd": 1e-8,  # rad/s: the same (measured ≤ 2e-11)
    "tau": 1e-8,  # N·m: the same (measured ≤ 8e-11)
    "q_command": 1e-9,  # rad: the same (measured ≤ 8e-13)
    "tau_ff": 0.0,  # ik sends none; ik_dob's and the policy's are bit for bit
    "target": 1e-9,  # m / quaternion: the clutch reference at engagement (measured ≤ 1e-13)
    "hand": 1e-9,  # the batched palm quaternion (1 ulp) and ik's path (measured ≤ 2e-13)
    "grippers": 0.0,
    "wrench": 0.0,  # the drawn palm forces
    "env": 1e-6,  # float32 observation: ulp ≤ 2.4e-7 for |x| ≤ 2
}
BATCHED_EXACT = ("q", "qd", "tau", "q_command", "tau_ff")
BATCHED_EXACT_CONTROLLERS = ("ik_dob", "policy:models/student")
"""Controllers whose joint fields the batched env reproduces bit for bit today (measured)."""
BATCHED_FLAGS = ("engaged", "held")
"""Compared exactly; ``success`` by its first tick (± 1, see the module docstring); the env
does not report ``frames``."""
SUCCESS_LAG_TICKS = 1


def _cases(fast: tuple[str, ...]) -> list:
    return [pytest.param(c, id=c.slug, marks=() if c.slug in fast else _WHOLE_GRID) for c in CASES]


@pytest.fixture(scope="module")
def manifest() -> dict:
    return load_manifest()


def _golden(manifest: dict, case: Case) -> tuple[dict, dict[str, np.ndarray]]:
    return manifest_case(manifest, case), load_fixture(case)


def _check_dtype(trace: Trace, entry: dict) -> None:
    if trace.inference_dtype != entry["inference_dtype"]:
        pytest.skip(
            f"recorded with the policy in {entry['inference_dtype']}, this machine rolls it out "
            f"in {trace.inference_dtype} (no C compiler for the int8 kernel?)"
        )


def test_the_fixtures_cover_every_case_and_stay_small(manifest):
    files = sorted(p.name for p in FIXTURES.glob("*.npz"))
    assert files == sorted(f"{c.slug}.npz" for c in CASES)
    assert [e["file"] for e in manifest["cases"]] == [f"{c.slug}.npz" for c in CASES]
    assert set(manifest["fields"]) == set(FIELDS)
    assert manifest["reason"] and len(manifest["commit"]) == 40
    assert all(
        e["recorded"]["reason"] and len(e["recorded"]["commit"]) == 40 for e in manifest["cases"]
    )
    sizes = [(FIXTURES / f).stat().st_size for f in files]
    assert max(sizes) <= 200 * 1024 and sum(sizes) <= 2 * 1024 * 1024, sizes


@pytest.mark.parametrize("case", CASES, ids=[c.slug for c in CASES])
def test_the_per_episode_loop_reproduces_its_golden_trace(case, manifest):
    entry, fixture = _golden(manifest, case)
    trace = per_episode_trace(case)
    _check_dtype(trace, entry)
    where = first_difference(fixture, trace.arrays)
    assert where is None, f"{case.slug}: {where}; {RERECORD}"
    now = digests(trace.arrays)
    moved = [k for k in FIELDS if now[k] != entry["digests"][k]]
    assert not moved, f"{case.slug}: {moved} moved after the stored rows; {RERECORD}"
    assert trace.summary() == {k: entry[k] for k in trace.summary()}


@pytest.mark.parametrize("case", _cases(FAST_MCAP))
def test_record_session_writes_the_golden_tick_stream(case, manifest, tmp_path):
    entry, _ = _golden(manifest, case)
    if case.controller.startswith("policy:"):
        _check_dtype(per_episode_trace(case), entry)
    path = record_session_mcap(case, tmp_path)
    want = entry["mcap"]["topics"]
    got = mcap_topic_digests(path)
    assert sorted(got) == sorted(want)
    moved = {t: (got[t][0], want[t][0]) for t in want if got[t] != want[t]}
    assert not moved, f"{case.slug}: topics moved (count now, golden): {moved}; {RERECORD}"
    ticks = mcap_tick_digests(path)
    assert sorted(ticks) == sorted(MCAP_TICK_COLUMNS) == sorted(entry["mcap"]["ticks"])
    assert {k: ticks[k] for k in ticks} == {k: entry["digests"][k] for k in ticks}


def _check_batched(case: Case, trace: Trace, entry: dict, fixture: dict, slot: int) -> None:
    """One batched slot's trace against the golden one, within :data:`BATCHED_ATOL`."""
    _check_dtype(trace, entry)
    label = f"{case.slug} slot {slot}"
    assert trace.ticks == entry["ticks"], label
    assert trace.outcome == entry["outcome"] and trace.success == entry["success"], label
    first, want_first = trace.first_success_tick, entry["first_success_tick"]
    assert (first is None) == (want_first is None), label
    if first is not None:
        assert 0 <= first - want_first <= SUCCESS_LAG_TICKS, (label, first, want_first)
    assert first_difference(fixture, trace.arrays, fields=BATCHED_FLAGS) is None, label
    dev = max_deviation(fixture, trace.arrays, tuple(BATCHED_ATOL))
    over = {k: v for k, v in dev.items() if v > BATCHED_ATOL[k]}
    assert not over, f"{label}: beyond BATCHED_ATOL: {over}"
    if case.controller in BATCHED_EXACT_CONTROLLERS:
        now = digests(trace.arrays)
        moved = [k for k in BATCHED_EXACT if now[k] != entry["digests"][k]]
        assert not moved, f"{label}: no longer bit for bit: {moved} (max |Δ| {dev})"


@pytest.mark.parametrize("case", _cases(FAST_BATCHED))
def test_the_batched_env_at_n1_follows_the_golden_trace(case, manifest):
    entry, fixture = _golden(manifest, case)
    (trace,) = batched_traces(case, 1, nthread=1)
    _check_batched(case, trace, entry, fixture, 0)


@pytest.mark.parametrize("case", _cases(FAST_SLOTS))
def test_every_slot_of_the_batched_env_at_n8_follows_the_golden_trace(case, manifest):
    entry, fixture = _golden(manifest, case)
    traces = batched_traces(case, 8, nthread=2)
    for k, trace in enumerate(traces):
        _check_batched(case, trace, entry, fixture, k)
    first = digests(traces[0].arrays)
    assert all(digests(t.arrays) == first for t in traces[1:])  # slots are independent


def test_the_comparison_finds_one_ulp_and_names_the_field_and_tick():
    """The checks can fail: one ulp at a stored row is named (field, tick); one ulp at a tick
    between the stored rows changes that field's digest and no other."""
    case = CASES[0]
    fixture = load_fixture(case)
    rows, ticks = fixture["rows"], len(fixture["success"])
    arrays = {}
    for k, (dtype, shape, *_rest) in FIELDS.items():
        if k in FLAG_FIELDS:
            arrays[k] = fixture[k].copy()
        else:
            arrays[k] = np.zeros((ticks, *shape), dtype=dtype)
            arrays[k][rows] = fixture[k]
    assert first_difference(fixture, arrays) is None
    before = digests(arrays)
    tick = int(rows[7])
    arrays["qd"][tick, 3] = np.nextafter(arrays["qd"][tick, 3], np.inf)
    assert first_difference(fixture, arrays).startswith(f"qd at tick {tick}: max |Δ| ")
    assert first_difference(fixture, arrays, atol=1e-12) is None
    hidden = int(np.setdiff1d(np.arange(ticks), rows)[0])
    arrays["tau"][hidden, 0] = np.nextafter(arrays["tau"][hidden, 0], np.inf)
    after = digests(arrays)
    assert sorted(k for k in FIELDS if after[k] != before[k]) == ["qd", "tau"]

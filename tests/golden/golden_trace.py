"""Golden traces of today's teleop tick (issue #24 item 2): what one episode does, per tick.

A *case* is (task, controller spec, palm force N, seed). Its trace is one whole episode run the
way ``evaluate`` runs it (:func:`teleop_data.evaluation._cell_loop`: the task's sim under
``ForceConfig(magnitude_n=force)``, the controller, the default scripted operator), one row per
50 Hz control tick, from :class:`teleop_data.loop.TickRecord`:

- the fields of :data:`FIELDS` (joint state, the commands sent to the PD, motor torques, hand
  targets and palm poses, grippers, palm wrench, the observed environment state, clutch,
  safety holds, success, frames), each as an (n, …) array;
- a SHA-256 per field over the whole episode (bit-exact identity), and the episode's summary
  (ticks, success, first success tick, outcome).

A fixture (``tests/fixtures/golden/<case>.npz``) keeps the flags (:data:`FLAG_FIELDS`) at every
tick and the values at the rows of :func:`stored_rows` (the first :data:`DENSE_TICKS` ticks,
then every :data:`STRIDE`-th tick, and the last one) to stay small; the digests in the manifest
cover every tick. ``record_golden.py`` writes them; ``test_golden.py`` checks today's code
against them. :func:`batched_traces` runs the same cases through the batched env
(``G1TeleopVecEnv``), the controllers stepped per slot outside it.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import zipfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_data.contract import pack_vr

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "golden"
MANIFEST = FIXTURES / "manifest.json"
TASKS = ("pick_place", "door", "bimanual_insert")
CONTROLLERS = ("ik", "ik_dob", "policy:models/student")
FORCES_N = (0.0, 30.0)
SEED = 1000
"""Every case's episode seed: the first seed of docs/comparison.md's grid, the same for every
controller and force (paired episodes, as ``evaluate`` pairs them)."""
DENSE_TICKS = 50
STRIDE = 10

# name: (dtype, per-tick shape, units, what it is)
FIELDS: dict[str, tuple[str, tuple[int, ...], str, str]] = {
    "t": ("float64", (), "s", "control time at the start of the tick"),
    "q": ("float64", (14,), "rad", "true arm joint positions after the tick"),
    "qd": ("float64", (14,), "rad/s", "true arm joint velocities after the tick"),
    "tau": ("float64", (14,), "N·m", "mean motor torque during the tick"),
    "q_command": ("float64", (14,), "rad", "joint targets sent to the PD (after safety)"),
    "tau_ff": ("float64", (14,), "N·m", "feed-forward torques sent to the PD (after safety)"),
    "target": ("float64", (14,), "m, wxyz", "accepted hand targets (observation.vr), torso"),
    "hand": ("float64", (14,), "m, wxyz", "true palm poses after the tick, torso frame"),
    "grippers": ("float64", (2,), "1", "gripper closure commands [left, right]"),
    "wrench": ("float64", (12,), "N, N·m", "external palm wrench (force, torque) × 2, world"),
    "env": ("float64", (16,), "m, wxyz, rad", "observation.environment_state (before the tick)"),
    "engaged": ("bool", (2,), "", "clutch engaged per arm (observe time)"),
    "held": ("bool", (2,), "", "safety hold per arm"),
    "success": ("bool", (), "", "success detected and held (latched)"),
    "frames": ("int64", (), "", "controller frames that arrived during the tick"),
}
FLAG_FIELDS = ("engaged", "held", "success", "frames")
"""Stored at every tick (they compress to almost nothing); the others at :func:`stored_rows`."""
MCAP_SKIPPED_TOPICS = ("/teleop/recorder_health",)
"""Wall-clock content (queue lag, bytes written): different in every recording."""
MCAP_TICK_COLUMNS = {"t": "sim_time", **{k: k for k in FIELDS if k not in ("t", "wrench")}}
"""Trace field → ``conversions.recording.TickArrays`` column of the recorded ``/teleop/tick``."""


@dataclass(frozen=True)
class Case:
    """One golden episode: ``task`` under ``controller`` (a spec) at ``force_n`` N, ``seed``."""

    task: str
    controller: str
    force_n: float
    seed: int = SEED

    @property
    def slug(self) -> str:
        """The fixture's file stem, e.g. ``door__policy-models-student__30N``."""
        from teleop_data.evaluation import label_slug

        return f"{self.task}__{label_slug(self.controller)}__{self.force_n:g}N"


CASES: tuple[Case, ...] = tuple(Case(t, c, f) for t in TASKS for c in CONTROLLERS for f in FORCES_N)


@dataclass
class Trace:
    """One episode's per-tick fields (:data:`FIELDS`, full length) and its summary."""

    arrays: dict[str, np.ndarray]
    outcome: str | None  # "save" | "discard" (the operator ended it) | None (time ran out)
    inference_dtype: str | None = None  # a policy's rollout dtype (None: no policy)

    @property
    def ticks(self) -> int:
        return int(self.arrays["t"].shape[0])

    @property
    def success(self) -> bool:
        return bool(self.arrays["success"][-1])

    @property
    def first_success_tick(self) -> int | None:
        hit = np.flatnonzero(self.arrays["success"])
        return int(hit[0]) if hit.size else None

    def summary(self) -> dict:
        return {
            "ticks": self.ticks,
            "success": self.success,
            "first_success_tick": self.first_success_tick,
            "outcome": self.outcome,
        }


@dataclass
class Rows:
    """Per-tick values gathered into lists, one per field."""

    cols: dict[str, list] = field(default_factory=lambda: defaultdict(list))

    def add(self, **values) -> None:
        for k, v in values.items():
            self.cols[k].append(np.array(v, copy=True))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.stack(self.cols[k]).astype(FIELDS[k][0]) for k in FIELDS}


def quiet() -> None:
    """The safety layer warns on every held tick (as evaluate, keep it to errors)."""
    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)


def inference_dtype(controller) -> str | None:
    policy = getattr(controller, "policy", None)
    return None if policy is None else str(getattr(policy.config, "inference_dtype", "float32"))


def per_episode_trace(case: Case) -> Trace:
    """Run ``case`` through today's per-episode loop, as ``evaluate`` builds it."""
    from teleop_data.evaluation import _cell_loop

    quiet()
    loop = _cell_loop(case.controller, case.task, case.force_n, None)
    rows = Rows()

    def on_tick(r) -> None:
        rows.add(
            t=r.t,
            q=r.q,
            qd=r.qd,
            tau=r.tau,
            q_command=r.q_command,
            tau_ff=r.tau_ff,
            target=pack_vr(r.target_pos, r.target_quat),
            hand=pack_vr(r.hand_pos, r.hand_quat),
            grippers=r.grippers,
            wrench=r.wrench,
            env=r.obs.environment_state,
            engaged=r.engaged,
            held=r.held,
            success=r.success,
            frames=len(r.frames),
        )

    status = loop.run_episode(case.seed, on_tick=on_tick)
    return Trace(rows.arrays(), status.outcome, inference_dtype(loop.controller))


# ------------------------------------------------------------------------------ fixtures
def stored_rows(ticks: int) -> np.ndarray:
    """Tick indices whose values a fixture keeps: ``0 … DENSE_TICKS − 1``, every ``STRIDE``-th
    tick after, and the last one (sorted, unique)."""
    idx = np.arange(ticks)
    keep = (idx < DENSE_TICKS) | (idx % STRIDE == 0) | (idx == ticks - 1)
    return idx[keep]


def digest(a: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and C-order bytes (hex)."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def digests(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    return {k: digest(arrays[k]) for k in FIELDS}


def fixture_arrays(trace: Trace) -> dict[str, np.ndarray]:
    """What a fixture file holds: ``rows`` (the kept tick indices), the values of every field
    at those rows, and the flags at every tick (``<name>`` for both: the flags' first axis is
    the episode's ticks, the values' the kept rows)."""
    rows = stored_rows(trace.ticks)
    out = {"rows": rows}
    for k, a in trace.arrays.items():
        out[k] = a if k in FLAG_FIELDS else a[rows]
    return out


def write_fixture(path: Path, trace: Trace) -> None:
    """:func:`fixture_arrays` as a deflated ``.npz`` whose bytes depend only on the arrays (a
    fixed entry date: a re-recording that moves nothing leaves the file unchanged)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, a in fixture_arrays(trace).items():
            entry = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            entry.compress_type = zipfile.ZIP_DEFLATED
            with z.open(entry, "w") as f:
                np.lib.format.write_array(f, np.ascontiguousarray(a), allow_pickle=False)


def load_fixture(case: Case) -> dict[str, np.ndarray]:
    with np.load(FIXTURES / f"{case.slug}.npz") as z:
        return {k: z[k] for k in z.files}


def load_manifest() -> dict:
    return json.loads(MANIFEST.read_text(encoding="utf-8"))


def manifest_case(manifest: dict, case: Case) -> dict:
    for entry in manifest["cases"]:
        if entry["file"] == f"{case.slug}.npz":
            return entry
    raise KeyError(f"{case.slug}.npz is not in {MANIFEST}: re-record (see docs/design.md)")


def first_difference(
    fixture: dict[str, np.ndarray],
    arrays: dict[str, np.ndarray],
    atol: float = 0.0,
    fields: tuple[str, ...] = tuple(FIELDS),
) -> str | None:
    """Where ``arrays`` (full-length fields) first leave ``fixture`` by more than ``atol``
    (0: any bit), over ``fields``: "field at tick i: max |Δ| …" for the earliest (up to
    four), or None if nowhere."""
    rows = fixture["rows"]
    worst = []
    for k in fields:
        want = fixture[k]
        got = arrays[k] if k in FLAG_FIELDS else arrays[k][rows[rows < len(arrays[k])]]
        ticks = np.arange(len(want)) if k in FLAG_FIELDS else rows
        n = min(len(want), len(got))
        if n < len(want) or n < (len(arrays[k]) if k in FLAG_FIELDS else len(got)):
            worst.append((int(ticks[n - 1]) if n else 0, f"{k}: {len(want)} rows, got {len(got)}"))
        w, g = want[:n], got[:n]
        if w.dtype.kind == "f" and atol > 0:
            bad = ~np.isclose(g, w, rtol=0.0, atol=atol)
        else:
            bad = w != g
        bad = bad.reshape(n, -1).any(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            delta = np.abs(g[i].astype(float) - w[i].astype(float)).max()
            worst.append((int(ticks[i]), f"{k} at tick {ticks[i]}: max |Δ| {delta:.3g}"))
    if not worst:
        return None
    worst.sort()
    return "; ".join(text for _, text in worst[:4])


def max_deviation(
    fixture: dict[str, np.ndarray],
    arrays: dict[str, np.ndarray],
    fields: tuple[str, ...] = tuple(FIELDS),
) -> dict[str, float]:
    """Largest |actual − golden| per float field of ``fields`` over the fixture's kept rows
    (the rows both have)."""
    rows = fixture["rows"]
    out = {}
    for k in fields:
        if FIELDS[k][0] != "float64":
            continue
        n = min(len(rows), int(np.searchsorted(rows, len(arrays[k]))))
        out[k] = float(np.abs(arrays[k][rows[:n]] - fixture[k][:n]).max()) if n else 0.0
    return out


# ------------------------------------------------------------------------------ MCAP
def record_session_mcap(case: Case, out: Path) -> Path:
    """Record ``case`` with ``record-session``'s own code (one episode, scripted operator,
    unpaced) into the folder ``out``; the episode's MCAP file."""
    from recorders.session import RecordSession, SessionConfig

    cfg = SessionConfig(
        task=case.task,
        episodes=1,
        out=out,
        controller=case.controller,
        force_n=case.force_n,
        seed=case.seed,
        min_free_mb=0.0,
        status_interval_s=1e9,
    )
    result = RecordSession(cfg, stream=io.StringIO()).run()
    return out / result.episodes[0].file


def mcap_topic_digests(path: Path) -> dict[str, list]:
    """Per topic (but :data:`MCAP_SKIPPED_TOPICS`): [message count, SHA-256 over its messages
    in sequence order, each as (log time − the first tick's log time, payload)]. The log time
    is anchored at the session's wall-clock start, so only the offset is deterministic."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        msgs = sorted(
            (c.topic, m.sequence, m.log_time, m.data)
            for _, c, m in make_reader(f).iter_messages()
            if c.topic not in MCAP_SKIPPED_TOPICS
        )
    base = min(log for topic, _, log, _ in msgs if topic == "/teleop/tick")
    hashes: dict[str, hashlib._Hash] = {}
    counts: dict[str, int] = defaultdict(int)
    for topic, _, log, data in msgs:
        h = hashes.setdefault(topic, hashlib.sha256())
        h.update((log - base).to_bytes(8, "little", signed=True))
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
        counts[topic] += 1
    return {t: [counts[t], hashes[t].hexdigest()] for t in sorted(hashes)}


def mcap_tick_digests(path: Path) -> dict[str, str]:
    """The recorded ``/teleop/tick`` decoded (``conversions.recording.read_episode``): the
    digest of each trace field of :data:`MCAP_TICK_COLUMNS`, as the trace's own."""
    from conversions.recording import read_episode

    ticks = read_episode(path, controller=False, logs=False).ticks
    return {
        k: digest(np.asarray(getattr(ticks, col)).astype(FIELDS[k][0]))
        for k, col in MCAP_TICK_COLUMNS.items()
    }

"""Reading one recorded episode (``episode_*.mcap``) into numpy arrays.

Only :mod:`teleop_data.schemas` is shared with the recorder: topic names, schema names, metadata
record names and the protobuf classes. A file is read once into memory (episodes are ~1 MB), its
SHA-256 taken from the same bytes, and the messages of the topics asked for decoded in one pass.

Every problem is a :class:`~conversions.errors.RecordingError` that names the file: empty, not
MCAP, truncated (no footer: a crash leftover that ``recover-session`` should rebuild), corrupt
(CRC or decompression failure), a topic with an unexpected schema, or no control ticks.

Arrays use the recording's own conventions (docs/design.md § Contract): torso-frame poses as
position (3) + quaternion wxyz (4), joint vectors in :data:`teleop_data.robot.ARM_JOINTS` order,
arm pairs ``[left, right]``; times in seconds of sim time unless the name ends in ``_ns``.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from conversions import mcap_scan
from conversions.errors import RecordingError
from teleop_data.schemas import (
    MESSAGE_CLASSES,
    METADATA_EPISODE,
    METADATA_RECOVERY,
    METADATA_SESSION,
    METADATA_SUMMARY,
    READABLE_FORMATS,
    RECORDING_FORMAT,
    TOPIC_CONTROLLER_INPUT,
    TOPIC_EPISODE,
    TOPIC_LOG,
    TOPIC_SAFETY,
    TOPIC_SCHEMAS,
    TOPIC_TF,
    TOPIC_TICK,
    TOPIC_WRENCH,
    v1,
)
from teleop_data.schemas.summary import EpisodeSummary
from teleop_data.schemas.tick import CONTROL_TICK, SCALAR_KINDS, TickField, TickSchema

MCAP_MAGIC = b"\x89MCAP0\r\n"
DEFAULT_CONTROL_DT = 0.02
"""s: the control period assumed when the session metadata has no ``rates`` record."""

_EVENT_NAMES = {v: k.lower() for k, v in v1.EpisodeEvent.Type.items()}
_LOG_LEVELS = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
N_JOINTS = 14


# ----------------------------------------------------------------------------- arrays
@dataclass
class TickArrays:
    """``/teleop/tick``: one row per recorded control tick, sorted by tick index.

    ``q``, ``qd``, ``tau`` are the true state after the tick and the mean motor torque during it;
    ``q_command``/``tau_ff`` what the PD received (after the safety layer); ``vr``, ``state``,
    ``task``, ``env`` the contract observation the controller acted on (before the tick);
    ``target`` the accepted hand targets and ``hand`` the true palm poses after the tick, both
    packed like ``observation.vr`` (14); ``expert_q_command``/``expert_tau_ff`` the expert's
    command for the same observation (DAgger labels), None in files recorded without one.
    The attributes are the ``column`` names of :data:`teleop_data.schemas.tick.TICK_FIELDS`.
    """

    tick: np.ndarray  # (n,) int64
    sim_time: np.ndarray  # (n,) s
    q: np.ndarray  # (n, 14) rad
    qd: np.ndarray  # (n, 14) rad/s
    tau: np.ndarray  # (n, 14) N·m
    q_command: np.ndarray  # (n, 14) rad
    tau_ff: np.ndarray  # (n, 14) N·m
    engaged: np.ndarray  # (n, 2) bool
    grippers: np.ndarray  # (n, 2) in [0, 1]
    held: np.ndarray  # (n, 2) bool
    vr: np.ndarray  # (n, 14)
    state: np.ndarray  # (n, 28)
    task: np.ndarray  # (n, 6)
    env: np.ndarray  # (n, 16)
    target: np.ndarray | None  # (n, 14); None when read with targets=False
    hand: np.ndarray  # (n, 14)
    success: np.ndarray  # (n,) bool
    frames: np.ndarray  # (n,) controller frames consumed by the tick
    expert_q_command: np.ndarray | None = None  # (n, 14) rad, DAgger labels; None: no expert
    expert_tau_ff: np.ndarray | None = None  # (n, 14) N·m, DAgger labels; None: no expert

    def __len__(self) -> int:
        return int(self.tick.size)


@dataclass
class WrenchArrays:
    """``/teleop/wrench``: true external wrench per palm (world frame) during each tick."""

    tick: np.ndarray  # (n,) int64
    wrench: np.ndarray  # (n, 12): left force (3), torque (3), right force, torque; N, N·m
    point: np.ndarray  # (n, 2, 3) world application points, m


@dataclass
class ControllerArrays:
    """``/teleop/controller_input``: raw controller frames as the source delivered them
    (WebXR reference space, y up), sorted by device time."""

    device_time: np.ndarray  # (n,) s, the source's clock
    receipt_time: np.ndarray  # (n,) s, control time of the tick that consumed the frame
    seq: np.ndarray  # (n,) int64
    pos: np.ndarray  # (n, 2, 3) m, y up
    quat: np.ndarray  # (n, 2, 4) wxyz, y up
    grip: np.ndarray  # (n, 2)
    trigger: np.ndarray  # (n, 2)
    tracked: np.ndarray  # (n, 2) bool
    buttons: list[tuple[frozenset[str], frozenset[str]]]  # pressed buttons, left and right

    def __len__(self) -> int:
        return int(self.device_time.size)


@dataclass(frozen=True)
class Event:
    """An EpisodeEvent (``kind`` is the lower-case type name, e.g. ``save``)."""

    sim_time: float
    tick: int
    kind: str
    detail: str = ""
    source: str = ""


@dataclass(frozen=True)
class LogLine:
    sim_time: float
    level: str
    text: str


@dataclass
class TfArrays:
    """``/tf``: per tick, every body's pose relative to its parent frame (``world`` or
    ``torso_link``), plus the palm sites relative to the torso."""

    children: tuple[str, ...]
    parents: tuple[str, ...]
    tick: np.ndarray  # (n,) int64
    pos: np.ndarray  # (n, k, 3)
    quat: np.ndarray  # (n, k, 4) wxyz


@dataclass
class EpisodeInfo:
    """An episode file's identity and metadata records (no messages)."""

    path: Path
    sha256: str
    size_bytes: int
    session: dict[str, str]
    episode: dict[str, str]
    summary: dict[str, str]
    recovery: dict[str, str] | None
    mcap_summary: object | None = field(default=None, repr=False, compare=False)
    """The file's ``mcap`` Summary (chunk index, channels), kept for reading its messages."""

    @property
    def control_dt(self) -> float:
        """s: the control period of the recording (session ``rates``)."""
        rates = _json(self.session.get("rates"), {})
        return float(rates.get("control_dt", DEFAULT_CONTROL_DT))

    @property
    def control_period_ns(self) -> int:
        return int(round(self.control_dt * 1e9))

    @property
    def task(self) -> str:
        return self.episode.get("task", "")

    @property
    def seed(self) -> int | None:
        s = self.episode.get("seed")
        return int(s) if s not in (None, "") else None

    @property
    def controller(self) -> str:
        return self.episode.get("controller", "")

    @property
    def episode_summary(self) -> EpisodeSummary:
        """The ``episode_summary`` record as typed values (defaults where it has none)."""
        return EpisodeSummary.from_metadata(self.summary)

    @property
    def outcome(self) -> str:
        """``save``, ``discard``, ``timeout``, ``interrupted`` or ``incomplete`` (no summary)."""
        return self.episode_summary.outcome

    @property
    def marked(self) -> str | None:
        return self.episode_summary.marked

    @property
    def success(self) -> bool:
        return self.episode_summary.success

    @property
    def recovered(self) -> bool:
        return self.recovery is not None or self.episode_summary.recovered

    @property
    def failed(self) -> bool:
        """Not a clean save: the episode timed out, was interrupted or never ended (recovered
        ``incomplete``), or the operator marked it a failure."""
        return self.outcome in ("timeout", "interrupted", "incomplete") or self.marked == "fail"

    @property
    def discarded(self) -> bool:
        return self.outcome == "discard"

    @property
    def layout(self) -> dict:
        return _json(self.episode.get("layout"), {})

    @property
    def force_n(self) -> float:
        return float(_json(self.episode.get("force"), {}).get("magnitude_n", 0.0) or 0.0)


@dataclass
class EpisodeRecording:
    """Everything the converter and the viewer use from one episode file."""

    info: EpisodeInfo
    ticks: TickArrays
    wrench: WrenchArrays | None
    controller: ControllerArrays | None
    events: list[Event] = field(default_factory=list)
    logs: list[LogLine] = field(default_factory=list)
    safety: list[LogLine] = field(default_factory=list)
    tf: TfArrays | None = None

    @property
    def path(self) -> Path:
        return self.info.path

    @property
    def duration_s(self) -> float:
        """s: the ticks' span, last tick start + one control period."""
        if len(self.ticks) == 0:
            return 0.0
        return float((self.ticks.tick[-1] - self.ticks.tick[0] + 1) * self.info.control_dt)


def _json(text: str | None, default):
    if not text:
        return default
    try:
        return json.loads(text)
    except ValueError:
        return default


# ----------------------------------------------------------------------------- decoding
def _poses(msgs: Sequence, name: str) -> np.ndarray:
    """(n, 14) from a repeated ``Pose`` field of two poses, message by message: position (3) +
    quaternion wxyz (4) each; NaN where a message has fewer than two."""
    out = np.full((len(msgs), 14), np.nan)
    for i, m in enumerate(msgs):
        poses = getattr(m, name)[:2]
        out[i, : 7 * len(poses)] = tuple(_pose_values(poses))
    return out


def _pose_values(poses) -> Iterable[float]:
    for pose in poses:
        p, o = pose.position, pose.orientation
        yield p.x
        yield p.y
        yield p.z
        yield o.w
        yield o.x
        yield o.y
        yield o.z


def _ticks(
    items: list[tuple[object, bytes]],
    path: Path,
    targets: bool = True,
    schema: TickSchema = CONTROL_TICK,
) -> TickArrays:
    """The ticks from (parsed message, its bytes) pairs (``targets``: decode the hand targets;
    without, ``target`` is None).

    The vectors come from one parse of all messages' bytes joined in tick order: protobuf
    merges concatenated messages by appending their repeated fields, so ``q`` of the merged
    message is every tick's 14 values in order, read into numpy in one pass (a third of the
    time of reading them message by message). A vector of the wrong length changes the
    merged count (unless another message's error cancels it exactly), and is then found and
    reported with its tick."""
    return TickArrays(**tick_columns(items, path, targets, schema))


def tick_columns(
    items: list[tuple[object, bytes]],
    path: Path,
    targets: bool = True,
    schema: TickSchema = CONTROL_TICK,
) -> dict[str, np.ndarray | None]:
    """:func:`_ticks`' arrays by ``column`` name, one per field of the tick table ``schema``
    (fields with no column are left out; an optional field absent from every tick is None)."""
    items.sort(key=lambda it: it[0].tick)
    msgs = [m for m, _ in items]
    n = len(msgs)
    tick = np.fromiter((m.tick for m in msgs), dtype=np.int64, count=n)
    if tick.size > 1 and np.any(np.diff(tick) == 0):
        dup = int(tick[np.flatnonzero(np.diff(tick) == 0)[0]])
        raise RecordingError(path, f"tick {dup} appears twice in {TOPIC_TICK}")
    merged = type(msgs[0])()
    merged.ParseFromString(b"".join(raw for _, raw in items))
    out: dict[str, np.ndarray | None] = {}
    for f in schema.fields:
        if not f.column:
            continue
        if f.kind in SCALAR_KINDS:
            out[f.column] = np.fromiter((getattr(m, f.name) for m in msgs), f.dtype, count=n)
        elif f.kind == "poses":
            out[f.column] = _pose_column(merged, msgs, f) if targets or f.name != "target" else None
        else:
            out[f.column] = _vector_column(merged, msgs, f, path)
    return out


def _vector_column(merged, msgs: list, f: TickField, path: Path) -> np.ndarray | None:
    """(n, width) values of vector field ``f`` from the merged message; None for an optional
    field no tick carries. RecordingError names the first tick of the wrong length."""
    n = len(msgs)
    values = getattr(merged, f.name)
    if f.optional and len(values) == 0:
        return None
    if len(values) != n * f.width:
        m = next((m for m in msgs if len(getattr(m, f.name)) != f.width), msgs[0])
        got = len(getattr(m, f.name))
        what = "the contract needs" if not f.optional else "a labelled tick has"
        raise RecordingError(
            path, f"{f.name} has {got} values in tick {m.tick} where {what} {f.width}"
        )
    return np.fromiter(values, dtype=f.dtype, count=n * f.width).reshape(n, f.width)


def _pose_column(merged, msgs: list, f: TickField) -> np.ndarray:
    """(n, 7 × width) poses of ``f``: position (3) + quaternion wxyz (4) each; NaN-padded rows
    where a message has fewer poses."""
    n = len(msgs)
    values = getattr(merged, f.name)
    if f.width != 2 or len(values) != 2 * n:
        return _poses(msgs, f.name)
    return np.fromiter(_pose_values(values), dtype=float, count=n * 14).reshape(n, 14)


def _wrench_values(palms) -> Iterable[float]:
    for palm in palms:
        f, t, p = palm.force, palm.torque, palm.point
        yield f.x
        yield f.y
        yield f.z
        yield t.x
        yield t.y
        yield t.z
        yield p.x
        yield p.y
        yield p.z


def _wrench(items: list[tuple[object, bytes]]) -> WrenchArrays:
    """Wrenches from (parsed message, bytes) pairs; both palms of every tick come from one
    merged parse (as in :func:`_ticks`) unless some message lacks a palm (then zeros)."""
    items.sort(key=lambda it: it[0].tick)
    msgs = [m for m, _ in items]
    n = len(msgs)
    tick = np.fromiter((m.tick for m in msgs), dtype=np.int64, count=n)
    merged = type(msgs[0])()
    merged.ParseFromString(b"".join(raw for _, raw in items))
    if len(merged.palms) == 2 * n:
        v = np.fromiter(_wrench_values(merged.palms), dtype=float, count=18 * n).reshape(n, 2, 9)
        return WrenchArrays(tick=tick, wrench=v[:, :, :6].reshape(n, 12), point=v[:, :, 6:].copy())
    v = np.zeros((n, 2, 9))
    for i, m in enumerate(msgs):
        palms = m.palms[:2]
        v[i, : len(palms)] = np.reshape(tuple(_wrench_values(palms)), (len(palms), 9))
    return WrenchArrays(tick=tick, wrench=v[:, :, :6].reshape(n, 12), point=v[:, :, 6:].copy())


def _controller(msgs: list) -> ControllerArrays:
    msgs.sort(key=lambda m: (m.device_time, m.seq))
    n = len(msgs)
    pos = np.zeros((n, 2, 3))
    quat = np.zeros((n, 2, 4))
    sc = np.zeros((n, 2, 3))
    buttons = []
    for i, m in enumerate(msgs):
        pair = []
        for k, h in enumerate((m.left, m.right)):
            p, o = h.position, h.orientation
            pos[i, k] = (p.x, p.y, p.z)
            quat[i, k] = (o.w, o.x, o.y, o.z)
            sc[i, k] = (h.grip, h.trigger, h.tracked)
            pair.append(frozenset(h.buttons))
        buttons.append((pair[0], pair[1]))
    return ControllerArrays(
        device_time=np.fromiter((m.device_time for m in msgs), dtype=float, count=n),
        receipt_time=np.fromiter((m.receipt_time for m in msgs), dtype=float, count=n),
        seq=np.fromiter((m.seq for m in msgs), dtype=np.int64, count=n),
        pos=pos,
        quat=quat,
        grip=sc[:, :, 0].copy(),
        trigger=sc[:, :, 1].copy(),
        tracked=sc[:, :, 2].astype(bool),
        buttons=buttons,
    )


def _tf_time_ns(m) -> int:
    """Sim time of a /tf message, ns, from its transforms' own stamp (publish_time was sim
    time before log and publish time changed to the simulation and wall clocks)."""
    if not m.transforms:
        return 0
    ts = m.transforms[0].timestamp
    return ts.seconds * 1_000_000_000 + ts.nanos


def _tf(msgs: list, path: Path) -> TfArrays | None:
    if not msgs:
        return None
    msgs.sort(key=lambda tm: tm[0])
    first = msgs[0][1].transforms
    children = tuple(t.child_frame_id for t in first)
    parents = tuple(t.parent_frame_id for t in first)
    n, k = len(msgs), len(children)
    pos = np.empty((n, k, 3))
    quat = np.empty((n, k, 4))
    for i, (_, m) in enumerate(msgs):
        if len(m.transforms) != k:
            raise RecordingError(
                path, f"/tf message {i} has {len(m.transforms)} transforms, not {k}"
            )
        for j, t in enumerate(m.transforms):
            a, r = t.translation, t.rotation
            pos[i, j] = (a.x, a.y, a.z)
            quat[i, j] = (r.w, r.x, r.y, r.z)
    tick = np.fromiter((tm[0] for tm in msgs), dtype=np.int64, count=n)
    return TfArrays(children, parents, tick, pos, quat)


# ----------------------------------------------------------------------------- entry point
def check_mcap_bytes(path: Path, data: bytes) -> None:
    """Raise RecordingError for an empty, non-MCAP or truncated file (checks the magic bytes
    at both ends; a crash leftover lacks the trailing ones)."""
    if not data:
        raise RecordingError(
            path, "empty file (0 bytes): the recorder stopped before its first flush; delete it"
        )
    if not data.startswith(MCAP_MAGIC):
        raise RecordingError(path, "not an MCAP file (it does not start with the MCAP magic)")
    if not data.endswith(MCAP_MAGIC):
        raise RecordingError(
            path,
            f"truncated MCAP (no footer after {len(data)} bytes): an unfinished recording; "
            "run `recover-session` on its folder to rebuild it, or pass --skip-bad to convert "
            "the other files",
        )


def read_bytes(path: Path | str) -> bytes:
    """The file's bytes, checked to be a whole MCAP file (RecordingError otherwise)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RecordingError(path, f"cannot read: {e.strerror or e}") from e
    check_mcap_bytes(path, data)
    return data


def _damaged(path: Path, e: Exception) -> RecordingError:
    return RecordingError(
        path,
        f"corrupt MCAP ({type(e).__name__}: {e}); re-record it, or pass --skip-bad to convert "
        "the other files",
    )


def read_info(
    path: Path | str, data: bytes | None = None, sha256: str | None = None
) -> EpisodeInfo:
    """The metadata records of ``path`` (``data``: its bytes, if already read)."""
    path = Path(path)
    data = read_bytes(path) if data is None else data
    try:
        reader = make_reader(io.BytesIO(data))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        file_summary = reader.get_summary()  # cached by the reader: no second parse
    except Exception as e:  # mcap raises many types; all mean a damaged file
        raise _damaged(path, e) from e
    session = meta.get(METADATA_SESSION, {})
    teleop_topics = {c.topic for c in file_summary.channels.values()} if file_summary else set()
    if not session and METADATA_EPISODE not in meta and TOPIC_TICK not in teleop_topics:
        raise RecordingError(
            path,
            "not a teleop recording: no session or episode metadata and no "
            f"{TOPIC_TICK} channel; convert only files written by record-session",
        )
    fmt = session.get("recording_format")
    if fmt is not None and fmt not in READABLE_FORMATS:
        raise RecordingError(
            path,
            f"recording format {fmt!r}; this converter reads {', '.join(READABLE_FORMATS)} "
            f"(it writes {RECORDING_FORMAT}): a newer recorder made it, update this checkout",
        )
    return EpisodeInfo(
        path=path,
        sha256=sha256 or hashlib.sha256(data).hexdigest(),
        size_bytes=len(data),
        session=session,
        episode=meta.get(METADATA_EPISODE, {}),
        summary=meta.get(METADATA_SUMMARY, {}),
        recovery=meta.get(METADATA_RECOVERY),
        mcap_summary=file_summary,
    )


def read_episode(
    path: Path | str,
    *,
    controller: bool = True,
    tf: bool = False,
    logs: bool = True,
    targets: bool = True,
    data: bytes | None = None,
    info: EpisodeInfo | None = None,
) -> EpisodeRecording:
    """Read ``path`` (a finished ``episode_*.mcap``). ``controller``/``tf``/``logs`` choose the
    optional streams (ticks, wrenches, events and metadata are always read), ``targets``
    whether the ticks' hand targets are decoded (the dataset does not use them); ``data`` and
    ``info`` skip reading the bytes or the metadata again."""
    path = Path(path)
    data = read_bytes(path) if data is None else data
    info = read_info(path, data) if info is None else info
    topics = [TOPIC_TICK, TOPIC_WRENCH, TOPIC_EPISODE]
    if controller:
        topics.append(TOPIC_CONTROLLER_INPUT)
    if tf:
        topics.append(TOPIC_TF)
    if logs:
        topics += [TOPIC_LOG, TOPIC_SAFETY]
    by_topic = _messages_by_topic(path, data, info, topics)
    if not by_topic[TOPIC_TICK]:
        raise RecordingError(path, f"no control ticks ({TOPIC_TICK}): nothing to convert")
    rec = EpisodeRecording(
        info=info,
        ticks=_ticks(by_topic[TOPIC_TICK], path, targets),
        wrench=_wrench(by_topic[TOPIC_WRENCH]) if by_topic[TOPIC_WRENCH] else None,
        controller=_controller(by_topic[TOPIC_CONTROLLER_INPUT]) if controller else None,
    )
    rec.events = sorted(
        (
            Event(
                e.sim_time, int(e.tick), _EVENT_NAMES.get(e.type, str(e.type)), e.detail, e.source
            )
            for e in by_topic[TOPIC_EPISODE]
        ),
        key=lambda e: (e.tick, e.sim_time),
    )
    if logs:
        rec.logs = sorted(
            (
                LogLine(
                    m.timestamp.seconds + m.timestamp.nanos * 1e-9,
                    _LOG_LEVELS.get(int(m.level), "info"),
                    m.message,
                )
                for m in by_topic[TOPIC_LOG]
            ),
            key=lambda x: x.sim_time,
        )
        rec.safety = sorted(
            (LogLine(m.sim_time, "warning", "; ".join(m.reasons)) for m in by_topic[TOPIC_SAFETY]),
            key=lambda x: x.sim_time,
        )
    if tf:
        period = info.control_period_ns
        rec.tf = _tf([(int(round(pt / period)), m) for pt, m in by_topic[TOPIC_TF]], path)
    return rec


def _messages_by_topic(
    path: Path, data: bytes, info: EpisodeInfo, topics: list[str]
) -> dict[str, list]:
    """The parsed messages of ``topics``, checked against their schemas: /tf as (publish time,
    message), ticks and wrenches as (message, bytes) for the merged parse, others as
    messages."""
    by_topic: dict[str, list] = {t: [] for t in topics}
    try:
        for msg in mcap_scan.iter_messages(data, topics, info.mcap_summary):
            expected = TOPIC_SCHEMAS.get(msg.topic)
            if msg.schema != expected:
                raise RecordingError(
                    path,
                    f"topic {msg.topic} carries {msg.schema or 'no schema'}, expected {expected}",
                )
            m = MESSAGE_CLASSES[expected]()
            m.ParseFromString(msg.data)
            if msg.topic == TOPIC_TF:
                by_topic[TOPIC_TF].append((_tf_time_ns(m), m))
            elif msg.topic in (TOPIC_TICK, TOPIC_WRENCH):
                by_topic[msg.topic].append((m, msg.data))
            else:
                by_topic[msg.topic].append(m)
    except RecordingError:
        raise
    except Exception as e:  # mcap/zstd/protobuf raise many types; all mean a damaged file
        raise _damaged(path, e) from e
    return by_topic


def find_episode_files(inputs: Iterable[Path | str]) -> tuple[list[Path], list[Path]]:
    """Episode files under ``inputs`` (folders searched recursively for ``*.mcap``, files taken
    as given), in a stable order, and the unfinished ``*.mcap.part`` files seen on the way."""
    files: list[Path] = []
    parts: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            files += sorted(q for q in p.rglob("*.mcap") if q.is_file())
            parts += sorted(p.rglob("*.mcap.part"))
        elif p.is_file():
            files.append(p)
        elif p.name.endswith(".mcap") or p.suffix:
            raise RecordingError(p, "no such file")
        else:
            raise RecordingError(p, "no such folder")
    seen: set[Path] = set()
    unique = []
    for f in files:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique, parts

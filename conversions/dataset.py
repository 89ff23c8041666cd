"""Recorded sessions → a LeRobot v3 dataset (docs/design.md § Conversion).

:func:`convert_sessions` finds the episode files, keeps the saved ones (discarded ones never,
failed and recovered ones only when asked), resamples each onto the dataset grid
(:mod:`conversions.frames`) and writes one LeRobot episode per gap-free piece. The dataset is
built in ``<root>.tmp-<pid>`` next to the target (a copy of it with ``append``), ``finalize()``
always runs, and only a complete, checked dataset is renamed into place; on any failure the
temporary root is removed and an existing dataset stays as it was.

Per-episode provenance (LeRobot 0.6.1 has no place for extra per-episode fields) is a sidecar,
``meta/provenance.jsonl``: one JSON object per dataset episode, keyed by ``episode_index``, with
the source file, its SHA-256, outcome, marks, recovered flag, seed, task, controller, layout,
tick range and where the dynamics values came from. ``append`` skips files whose SHA-256 is
already listed, so converting the same sessions twice adds nothing.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from conversions.dataset_writer import DatasetWriter
from conversions.errors import ConversionError, NoInputError, RecordingError
from conversions.features import ROBOT_TYPE, dataset_features, task_prompt
from conversions.frames import (
    ACTION_SOURCES,
    EpisodePieces,
    ResampleConfig,
    build_pieces,
    episode_dynamics,
)
from conversions.lerobot_io import VIDEO_BACKEND, quiet_lerobot
from conversions.progress import Progress
from conversions.recording import (
    EpisodeInfo,
    find_episode_files,
    read_bytes,
    read_episode,
    read_info,
)
from conversions.verify import verify_dataset

WRITERS = ("direct", "lerobot")
PROVENANCE_FILE = Path("meta") / "provenance.jsonl"
INFO_FILE = Path("meta") / "info.json"


@dataclass(frozen=True)
class ConvertConfig:
    """What :func:`convert_sessions` builds. ``root`` is the dataset folder, ``repo_id`` its
    LeRobot name (``owner/name``); ``append`` adds to an existing dataset, ``overwrite`` rebuilds
    it; ``include_failed``/``include_recovered`` admit those episodes; ``skip_bad`` skips
    unreadable files (with a message) instead of stopping; ``writer`` is ``direct``
    (:class:`~conversions.dataset_writer.DatasetWriter`, ~20× faster) or ``lerobot``
    (LeRobot's own ``add_frame`` + ``save_episode``); both write the same dataset (tested).
    ``action_source`` is ``executed`` (what the motors got) or ``expert`` (the DAgger labels of
    files recorded with ``record-session --expert``; a file without them is refused)."""

    root: Path
    repo_id: str = "local/g1_teleop"
    resample: ResampleConfig = field(default_factory=ResampleConfig)
    append: bool = False
    overwrite: bool = False
    include_failed: bool = False
    include_recovered: bool = False
    skip_bad: bool = False
    writer: str = "direct"
    progress: bool = True
    action_source: str = "executed"

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))
        if self.action_source not in ACTION_SOURCES:
            raise ValueError(
                f"ConvertConfig.action_source must be one of {', '.join(ACTION_SOURCES)}, got "
                f"{self.action_source!r}"
            )
        if self.writer not in WRITERS:
            raise ValueError(
                f"ConvertConfig.writer must be one of {', '.join(WRITERS)}, got {self.writer!r}"
            )
        if self.append and self.overwrite:
            raise ValueError("ConvertConfig: append and overwrite exclude each other; pick one")
        parts = self.repo_id.split("/")
        if len(parts) != 2 or not all(parts):
            raise ValueError(
                f"ConvertConfig.repo_id must look like 'owner/name', got {self.repo_id!r}"
            )


@dataclass(frozen=True)
class Skipped:
    path: Path
    reason: str


@dataclass
class ConversionReport:
    """What a conversion did. ``recorded_s`` s of episodes added; ``wall_s`` s it took."""

    root: Path
    added: list[dict] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)
    total_episodes: int = 0
    total_frames: int = 0
    recorded_s: float = 0.0
    wall_s: float = 0.0
    changed: bool = False

    def summary(self) -> str:
        n_frames = sum(r["frames"] for r in self.added)
        head = (
            f"{len(self.added)} episode(s), {n_frames} frames ({self.recorded_s:.1f} s) added"
            if self.changed
            else "nothing added"
        )
        return (
            f"{head}; {self.root}: {self.total_episodes} episode(s), {self.total_frames} frames"
            + (f"; {len(self.skipped)} file(s) skipped" if self.skipped else "")
        )


# ----------------------------------------------------------------------------- helpers
def load_provenance(root: Path) -> list[dict]:
    """The provenance records of the dataset at ``root`` (empty when it has none)."""
    p = Path(root) / PROVENANCE_FILE
    if not p.exists():
        return []
    out = []
    for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except ValueError as e:
                raise ConversionError(f"{p}:{n}: not JSON ({e}); the sidecar is damaged") from e
    return out


def write_provenance(root: Path, records: Sequence[dict]) -> None:
    p = Path(root) / PROVENANCE_FILE
    p.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in records)
    p.write_text(text, encoding="utf-8")


def _read_info_json(root: Path) -> dict:
    p = Path(root) / INFO_FILE
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConversionError(f"{root} is not a readable LeRobot dataset ({p}: {e})") from e


def _check_compatible(root: Path, info: dict, fps: int) -> None:
    """An existing dataset must have our features and fps to be appended to."""
    if int(info.get("fps", -1)) != fps:
        raise ConversionError(
            f"the dataset at {root} is at {info.get('fps')} fps; convert with --fps "
            f"{info.get('fps')} to append to it, or choose another --root"
        )
    want = dataset_features()
    have = info.get("features", {})
    for k, ft in want.items():
        got = have.get(k)
        if (
            got is None
            or list(got.get("shape", [])) != list(ft["shape"])
            or got.get("dtype") != ft["dtype"]
        ):
            raise ConversionError(
                f"the dataset at {root} has no float32 {k} of shape {ft['shape']}: it was not "
                "made by convert-sessions from this contract; choose another --root"
            )


def _selection_reason(info: EpisodeInfo, config: ConvertConfig) -> str | None:
    """Why ``info``'s episode is left out (None: it is converted)."""
    if info.discarded:
        return "discarded by the operator"
    reasons = []
    if info.failed and not config.include_failed:
        why = f"marked {info.marked}" if info.marked == "fail" else f"outcome {info.outcome}"
        reasons.append(f"failed ({why}): pass --include-failed to convert it")
    if info.recovered and not config.include_recovered:
        reasons.append("recovered after a crash: pass --include-recovered to convert it")
    return "; ".join(reasons) or None


def provenance_record(
    info: EpisodeInfo,
    source: Path,
    pieces: EpisodePieces,
    k: int,
    episode_index: int,
    fps: int,
    dynamics_source: str,
    action_source: str = "executed",
) -> dict:
    piece = pieces.pieces[k]
    return {
        "episode_index": episode_index,
        "source_file": info.path.name,
        "source_path": str(source),
        "sha256": info.sha256,
        "bytes": info.size_bytes,
        "recording_format": info.session.get("recording_format", ""),
        "outcome": info.outcome,
        "marked": info.marked,
        "success": info.success,
        "failed": info.failed,
        "recovered": info.recovered,
        "task": info.task,
        "task_prompt": task_prompt(info.task),
        "seed": info.seed,
        "controller": info.controller,
        "input": info.episode.get("input", ""),
        "force_n": info.force_n,
        "model_hash": info.episode.get("model_hash", ""),
        "started_at": info.episode.get("started_at", ""),
        "layout": info.layout,
        "piece": piece.index,
        "pieces": len(pieces.pieces),
        "ticks": [piece.first_tick, piece.end_tick],
        "frames": piece.n_frames,
        "fps": fps,
        "duration_s": round(piece.n_frames / fps, 9),
        "filled_frames": piece.filled,
        "recorder_dropped_ticks": info.episode_summary.dropped_ticks,
        "dynamics_source": dynamics_source,
        "action_source": action_source,
        "expert": info.episode.get("expert", ""),
        "driver": info.episode.get("driver", ""),
    }


class _Lock:
    """An exclusive lock beside the dataset root, so two conversions cannot swap it at once."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.path = root.parent / f".{root.name}.convert.lock"
        self.fd: int | None = None

    def __enter__(self) -> _Lock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConversionError(
                f"another convert-sessions is writing {self.root}; wait for it to finish"
            ) from None
        self.fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
            try:
                self.path.unlink()
            except OSError:
                pass


class _LeRobotWriter:
    """LeRobot's own writing API (``add_frame`` per frame, ``save_episode``, ``finalize``): the
    reference the direct writer is checked against, and a fallback (``--writer lerobot``)."""

    def __init__(self, ds) -> None:
        self.ds = ds

    @classmethod
    def create(cls, root: Path, repo_id: str, fps: int, features: dict, robot_type: str):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset.create(
            repo_id,
            fps=fps,
            features=features,
            root=root,
            robot_type=robot_type,
            use_videos=False,
            video_backend=VIDEO_BACKEND,
        )
        return cls(ds)

    @classmethod
    def resume(cls, root: Path, repo_id: str):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        return cls(LeRobotDataset.resume(repo_id, root=root, video_backend=VIDEO_BACKEND))

    def add_episode(self, frames: dict, task: str) -> None:
        cols = list(frames.items())
        n = next(iter(frames.values())).shape[0]
        for i in range(n):
            frame = {name: arr[i] for name, arr in cols}
            frame["task"] = task
            self.ds.add_frame(frame)
        self.ds.save_episode()

    def finalize(self) -> None:
        self.ds.finalize()


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` still runs. A zombie (exited, not yet reaped) does not, though
    kill(pid, 0) succeeds on it: /proc says so where there is one."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:  # gone meanwhile, or no /proc here (then kill() is all we know)
        return not Path("/proc/self").exists()
    except OSError:
        return True
    return stat.rsplit(")", 1)[-1].split()[:1] != ["Z"]


def cleanup_stale(root: Path, say: Callable[[str], None]) -> None:
    """Remove what conversions killed before the end left beside ``root`` (their process is
    gone): temporary roots, and replaced datasets; a dataset whose swap was cut between its
    two renames (``root`` missing, ``root.old-<pid>`` present) is put back first."""
    leftovers = sorted(root.parent.glob(f"{root.name}.old-*")) + sorted(
        root.parent.glob(f"{root.name}.tmp-*")
    )
    for p in leftovers:
        pid = p.name.rsplit("-", 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if ".old-" in p.name and not root.exists():
            os.rename(p, root)
            say(f"restored {root} from {p.name}, left by a conversion cut off mid-swap")
        else:
            shutil.rmtree(p, ignore_errors=True)
            say(f"removed {p.name}, left by an interrupted conversion")


def _swap_into_place(tmp: Path, root: Path) -> None:
    """Rename ``tmp`` to ``root``, replacing an existing ``root`` (kept until the rename)."""
    if root.exists():
        old = root.with_name(f"{root.name}.old-{os.getpid()}")
        os.rename(root, old)
        try:
            os.rename(tmp, root)
        except BaseException:
            os.rename(old, root)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, root)


# ----------------------------------------------------------------------------- entry point
def convert_sessions(
    inputs: Iterable[Path | str],
    config: ConvertConfig,
    log: Callable[[str], None] | None = None,
) -> ConversionReport:
    """Convert the episode files under ``inputs`` into the dataset ``config.root``. Raises
    ConversionError (RecordingError for a bad file) with a message that says what to do."""
    t_start = time.perf_counter()
    say = log or (lambda _msg: None)
    inputs = [Path(p) for p in inputs]
    root = config.root.expanduser().absolute()
    report = ConversionReport(root=root)

    files, parts = find_episode_files(inputs)
    where = ", ".join(map(str, inputs))
    if parts:
        msg = (
            f"{len(parts)} unfinished .mcap.part file(s) left out (run recover-session on their "
            f"folder first): {', '.join(p.name for p in parts[:5])}"
            + (" …" if len(parts) > 5 else "")
        )
        report.messages.append(msg)
        say(msg)
    if not files:
        raise NoInputError(
            f"no episode files (*.mcap) in {where}; record some with `record-session --out DIR`"
        )
    with _Lock(root):
        return _convert_locked(files, where, root, config, report, say, t_start)


@dataclass
class _Build:
    """A conversion under way: the dataset being built in ``tmp`` (``ds``: its writer, opened
    at the first episode to add), the provenance of what it held (``existing``) and of what
    was added, and the next episode index."""

    root: Path
    tmp: Path
    config: ConvertConfig
    appending: bool
    existing: list[dict]
    features: dict
    ds: object | None = None
    added: list[dict] = field(default_factory=list)
    next_index: int = 0

    @property
    def fps(self) -> int:
        return self.config.resample.fps

    def open_writer(self):
        """The writer, created (or resumed on a copy of the dataset) at the first call."""
        if self.ds is None:
            writer_cls = DatasetWriter if self.config.writer == "direct" else _LeRobotWriter
            if self.tmp.exists():
                shutil.rmtree(self.tmp)
            if self.appending:
                shutil.copytree(self.root, self.tmp, symlinks=True)
                self.ds = writer_cls.resume(self.tmp, self.config.repo_id)
            else:
                self.ds = writer_cls.create(
                    self.tmp, self.config.repo_id, self.fps, self.features, ROBOT_TYPE
                )
        return self.ds

    def abandon(self) -> None:
        """After a failure: close the writer (its error is secondary) and drop ``tmp``."""
        if self.ds is not None:
            try:
                self.ds.finalize()
            except Exception:  # the original error matters more
                pass
        shutil.rmtree(self.tmp, ignore_errors=True)


@dataclass(frozen=True)
class _Selected:
    """An episode file chosen for conversion, read and cut into pieces."""

    path: Path
    info: EpisodeInfo
    prompt: str
    pieces: EpisodePieces
    dynamics_source: str


def _open_target(root: Path, config: ConvertConfig) -> tuple[bool, list[dict]]:
    """Check what is at ``root``: whether the conversion appends to it, and its provenance."""
    exists = root.exists()
    is_dataset = (root / INFO_FILE).is_file()
    if exists and not (config.append or config.overwrite):
        raise ConversionError(
            f"{root} already exists; pass --append to add new sessions to it, or --overwrite "
            "to rebuild it"
        )
    if exists and not is_dataset and any(root.iterdir()):
        raise ConversionError(
            f"{root} exists and is not a LeRobot dataset (no {INFO_FILE}); choose another "
            "--root (it is left untouched)"
        )
    appending = config.append and is_dataset
    if not appending:
        return False, []
    _check_compatible(root, _read_info_json(root), config.resample.fps)
    verify_dataset(root, _read_info_json(root))  # a damaged dataset is refused before any write
    existing = load_provenance(root)
    if len(existing) != int(_read_info_json(root).get("total_episodes", 0)):
        raise ConversionError(
            f"{root / PROVENANCE_FILE} lists {len(existing)} episodes but the dataset has "
            f"{_read_info_json(root).get('total_episodes')}: it was edited by another tool; "
            "rebuild it with --overwrite"
        )
    sources = {r.get("action_source", "executed") for r in existing}
    if sources - {config.action_source}:
        raise ConversionError(
            f"the dataset at {root} has actions from {', '.join(sorted(sources))}; append with "
            f"--action-source {sorted(sources)[0]}, or build a separate dataset for "
            f"--action-source {config.action_source}"
        )
    return True, existing


def _select(
    path: Path,
    config: ConvertConfig,
    known: dict[str, str],
    seen: dict[str, Path],
    report: ConversionReport,
) -> _Selected | None:
    """Read ``path`` and cut it into pieces, or note in ``report`` why it is skipped (None).
    Raises RecordingError or ValueError for a file that cannot be read."""
    data = read_bytes(path)
    info = read_info(path, data)
    if info.sha256 in known:
        report.skipped.append(Skipped(path, f"already in the dataset (as {known[info.sha256]})"))
        return None
    if info.sha256 in seen:
        report.skipped.append(Skipped(path, f"same content as {seen[info.sha256]}"))
        return None
    seen[info.sha256] = path
    reason = _selection_reason(info, config)
    if reason is not None:
        report.skipped.append(Skipped(path, reason))
        return None
    if not info.task:
        raise RecordingError(path, "its episode metadata names no task: not a record-session file?")
    prompt = task_prompt(info.task)
    rec = read_episode(path, controller=False, logs=False, targets=False, data=data, info=info)
    dyn, dyn_source = episode_dynamics(rec)
    pieces = build_pieces(rec, config.resample, dyn, config.action_source)
    return _Selected(path, info, prompt, pieces, dyn_source)


def _select_or_skip(
    path: Path,
    config: ConvertConfig,
    known: dict[str, str],
    seen: dict[str, Path],
    report: ConversionReport,
    say: Callable[[str], None],
) -> _Selected | None:
    """:func:`_select`, with unreadable files skipped (``--skip-bad``) or raised as
    RecordingError, and the resampler's messages passed on."""
    try:
        sel = _select(path, config, known, seen, report)
    except (RecordingError, ValueError) as e:
        err = e if isinstance(e, RecordingError) else RecordingError(path, str(e))
        if not config.skip_bad:
            raise err from e
        report.skipped.append(Skipped(path, f"unreadable: {err.problem}"))
        say(f"skipped {err}")
        return None
    if sel is None:
        return None
    for m in sel.pieces.messages:
        report.messages.append(m)
        say(m)
    if not sel.pieces.pieces:
        report.skipped.append(Skipped(path, "no piece long enough after the gaps"))
        return None
    return sel


def _add_pieces(build: _Build, sel: _Selected, report: ConversionReport) -> None:
    """Write each piece of ``sel`` as a dataset episode and note its provenance."""
    ds = build.open_writer()
    fps = build.fps
    for k, piece in enumerate(sel.pieces.pieces):
        ds.add_episode({name: piece.frames[name] for name in build.features}, sel.prompt)
        build.added.append(
            provenance_record(
                sel.info,
                sel.path,
                sel.pieces,
                k,
                build.next_index,
                fps,
                sel.dynamics_source,
                build.config.action_source,
            )
        )
        build.next_index += 1
        report.recorded_s += piece.n_frames / fps


def _nothing_added(
    build: _Build, where: str, report: ConversionReport, say: Callable[[str], None]
) -> ConversionReport:
    """No episode was added: an unchanged dataset when appending, else an error that counts
    the reasons."""
    if build.appending:
        meta = _read_info_json(build.root)
        report.total_episodes = int(meta.get("total_episodes", 0))
        report.total_frames = int(meta.get("total_frames", 0))
        say(f"nothing new to add; {build.root} is unchanged")
        return report
    counts: dict[str, int] = {}
    for s in report.skipped:
        key = s.reason.split(":")[0].split(" (")[0]
        counts[key] = counts.get(key, 0) + 1
    detail = "; ".join(f"{n} {k}" for k, n in counts.items())
    raise ConversionError(f"no episodes to convert in {where} ({detail})")


def _finish_and_swap(build: _Build) -> None:
    """Finalize the dataset, write its provenance, check its counts and rename it into place
    (``tmp`` removed on any failure, the old dataset untouched)."""
    root, tmp = build.root, build.tmp
    try:
        build.ds.finalize()
        records = build.existing + build.added
        write_provenance(tmp, records)
        meta = _read_info_json(tmp)
        want_frames = sum(r["frames"] for r in records)
        if (
            int(meta.get("total_episodes", -1)) != build.next_index
            or int(meta.get("total_frames", -1)) != want_frames
        ):
            raise ConversionError(
                f"the written dataset holds {meta.get('total_episodes')} episodes and "
                f"{meta.get('total_frames')} frames, expected {build.next_index} and "
                f"{want_frames}; nothing was changed at {root}"
            )
        _swap_into_place(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _import_lerobot() -> None:
    """Import what the writers use of LeRobot now, while the bar says so (~15 s the first
    time in a process), rather than inside the first episode."""
    import lerobot.datasets.dataset_metadata  # noqa: F401


def _convert_locked(
    files: list[Path],
    where: str,
    root: Path,
    config: ConvertConfig,
    report: ConversionReport,
    say: Callable[[str], None],
    t_start: float,
) -> ConversionReport:
    """The conversion, with the lock held: check the target, select and read each file, write
    its pieces into a temporary dataset, then finalize, verify and swap it into place."""
    cleanup_stale(root, say)
    appending, existing = _open_target(root, config)
    build = _Build(
        root=root,
        tmp=root.with_name(f"{root.name}.tmp-{os.getpid()}"),
        config=config,
        appending=appending,
        existing=existing,
        features=dataset_features(),
        next_index=len(existing),
    )
    known = {r["sha256"]: r["source_path"] for r in existing}
    seen: dict[str, Path] = {}
    with Progress(len(files), config.progress) as bar:
        say = bar.wrap(say)
        with quiet_lerobot():  # imports datasets (and LeRobot below): the slow start
            _import_lerobot()
            bar.phase("converting", restart_clock=True)
            try:
                for path in files:
                    sel = _select_or_skip(path, config, known, seen, report, say)
                    if sel is not None:
                        _add_pieces(build, sel, report)
                    bar.done_file(path, len(build.added))
            except BaseException:
                build.abandon()
                raise
            if build.ds is None:
                bar.phase("nothing added")
                report = _nothing_added(build, where, report, say)
                report.wall_s = time.perf_counter() - t_start
                return report
            bar.phase("finalizing")
            _finish_and_swap(build)
            bar.phase("done")
    report.added = build.added
    report.changed = True
    report.total_episodes = build.next_index
    report.total_frames = sum(r["frames"] for r in existing + build.added)
    report.wall_s = time.perf_counter() - t_start
    return report

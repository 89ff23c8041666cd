"""Conversion throughput: recorded episodes → LeRobot dataset, on one core.

Records a session first (``record-session --task pick_place --episodes N``) unless
``--recordings DIR`` names one, then converts it repeatedly into fresh dataset roots with the
process pinned to one CPU. The real-time factor is the recorded duration of the converted
episodes divided by the wall time of the whole conversion (``convert_sessions``: reading,
resampling, writing, ``finalize()``, the checks and the rename into place), median of the
repeats; LeRobot's import (once per process) is reported apart. The stages are timed on their
own too (reading + resampling without writing; the direct writer alone on the same frames), and
the whole conversion through LeRobot's own writing API (``--writer lerobot``: ``add_frame`` +
``save_episode``) for reference. Target: ≥ 100× real time.

    python benchmarks/bench_conversion.py --episodes 3 --repeats 5
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, pin_one_core, write_section  # noqa: E402
from conversions.dataset_writer import DatasetWriter
from conversions.features import ROBOT_TYPE, dataset_features, task_prompt

TARGET = 100.0
HEAD = (
    "| stage | median ms (all episodes) | best ms | median ms per episode "
    "| × real time (median) | × real time (best) |\n|---|---|---|---|---|---|"
)


def record(out: Path, episodes: int) -> None:
    exe = Path(sys.executable).parent / "record-session"
    cmd = [str(exe), "--task", "pick_place", "--episodes", str(episodes), "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def read_and_resample(files: list[Path]) -> tuple[float, list]:
    """s to read and resample every file (no dataset written), and the pieces."""
    from conversions.frames import ResampleConfig, build_pieces, episode_dynamics
    from conversions.recording import read_bytes, read_episode, read_info

    t0 = time.perf_counter()
    pieces = []
    for f in files:
        data = read_bytes(f)
        info = read_info(f, data)
        rec = read_episode(f, controller=False, logs=False, targets=False, data=data, info=info)
        dyn, _ = episode_dynamics(rec)
        pieces += build_pieces(rec, ResampleConfig(fps=50), dyn).pieces
    return time.perf_counter() - t0, pieces


def write_only(pieces: list, root: Path) -> float:
    """s for the direct writer alone to write these pieces: create, add each, finalize."""
    prompt = task_prompt("pick_place")
    t0 = time.perf_counter()
    w = DatasetWriter.create(root, "local/bench", 50, dataset_features(), ROBOT_TYPE)
    for p in pieces:
        w.add_episode(p.frames, prompt)
    w.finalize()
    return time.perf_counter() - t0


def convert(src: Path, root: Path, writer: str = "direct"):
    from conversions.dataset import ConvertConfig, convert_sessions

    if root.exists():
        shutil.rmtree(root)
    t0 = time.perf_counter()
    report = convert_sessions(
        [src],
        ConvertConfig(root=root, repo_id="local/bench", progress=False, writer=writer),
    )
    return time.perf_counter() - t0, report


def main() -> None:
    args = _parser().parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    work = Path(tempfile.mkdtemp(prefix="bench_conversion_"))
    try:
        src = args.recordings
        if src is None:
            src = work / "recordings"
            print(f"recording {args.episodes} pick_place episodes …", flush=True)
            record(src, args.episodes)
        body = _section(args, *_measure(args, src, work))
        print(body)
        if not args.no_write:
            write_section("conversion", body)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--recordings", type=Path, default=None, help="reuse this session folder")
    p.add_argument("--no-write", action="store_true", help="print only, leave docs alone")
    return p


def _measure(args: argparse.Namespace, src: Path, work: Path) -> tuple:
    """Load average, pinned CPU, LeRobot's import time (s), then ``--repeats`` conversions of
    ``src`` into ``work`` (wall, read + resample, write-only: lists of s), one through LeRobot's
    API (s) and the last conversion's report."""
    load = os.getloadavg()[0]
    cpu = pin_one_core()
    t0 = time.perf_counter()
    import lerobot.datasets.lerobot_dataset  # noqa: F401

    import_s = time.perf_counter() - t0
    files = sorted(src.rglob("episode_*.mcap"))
    convert(src, work / "warmup")  # first-use costs (lazy imports, caches)
    walls, reads, writes = [], [], []
    report = None
    for i in range(args.repeats):
        r, pieces = read_and_resample(files)
        reads.append(r)
        writes.append(write_only(pieces, work / f"w{i}"))
        w, report = convert(src, work / f"ds{i}")
        walls.append(w)
    slow_wall, _ = convert(src, work / "slow", writer="lerobot")
    return load, cpu, import_s, walls, reads, writes, slow_wall, report


def _section(
    args: argparse.Namespace,
    load: float,
    cpu: int | None,
    import_s: float,
    walls: list[float],
    reads: list[float],
    writes: list[float],
    slow_wall: float,
    report,
) -> str:
    """The ``conversion`` section of docs/benchmarks.md from :func:`_measure`'s numbers."""
    recorded = report.recorded_s
    wall = float(np.median(walls))
    read = float(np.median(reads))
    write = float(np.median(writes))
    frames = sum(a["frames"] for a in report.added)
    rtf = recorded / wall
    n_ep = len(report.added)
    rows = [
        ("whole conversion (`convert_sessions`, direct writer)", walls),
        ("of which: reading + resampling, no writing", reads),
        ("of which: the direct writer alone on the same frames", writes),
        ("whole conversion through LeRobot's API (`--writer lerobot`)", [slow_wall]),
    ]
    table = "\n".join(
        f"| {name} | {1000 * np.median(v):.0f} | {1000 * min(v):.0f} | "
        f"{1000 * np.median(v) / n_ep:.0f} | {recorded / np.median(v):.0f}× | "
        f"{recorded / min(v):.0f}× |"
        for name, v in rows
    )
    verdict = "met" if rtf >= TARGET else "missed"
    return f"""## Conversion: MCAP episodes → LeRobot dataset

Machine: {machine()}; pinned to CPU {cpu}. Command: \
`python benchmarks/bench_conversion.py --episodes {args.episodes} --repeats {args.repeats}`.

{n_ep} recorded pick_place episodes ({recorded:.1f} s, {frames} frames at 50 fps) converted \
into a fresh dataset {args.repeats} times (median and best wall time). Real-time factor = \
recorded seconds / wall seconds of the whole `convert_sessions` call (finding the files, \
hashing, reading, resampling, writing, `finalize()`, the count check and the rename into \
place). LeRobot's import ({import_s:.1f} s, once per process) is not included. Load average at \
the start: {load:.1f} (2 cores, shared with other jobs). Target ≥ {TARGET:.0f}× real time on \
one core: **{verdict}** ({rtf:.0f}× median, {recorded / min(walls):.0f}× best).

{HEAD}
{table}

Reading: the dataset is written by `conversions/dataset_writer.py`, which builds each \
episode's Arrow table from the numpy frames and computes LeRobot's per-episode statistics \
(including the 5,000-bin histogram quantiles) vectorised over all dimensions, with LeRobot's \
own metadata functions for `info.json`, tasks and the aggregated `stats.json`. The files equal \
those of LeRobot's own API on the same recordings (tests: data, episode rows and tasks \
identical, per-episode statistics bit-equal, dataset statistics within 1e-9) and read back \
with `LeRobotDataset`. Through LeRobot's API the same conversion runs at \
{recorded / slow_wall:.0f}× (`add_frame` per frame, `datasets.Dataset.from_dict`, a Python \
histogram loop per dimension, the image-embedding map). Of the direct path's time, reading \
(chunk decompression, protobuf decoding through one merged parse per topic) and resampling take \
{100 * read / wall:.0f} %, writing {100 * write / wall:.0f} %."""


if __name__ == "__main__":
    main()

"""Conversion throughput: recorded episodes → LeRobot dataset, on one core.

Records a session first (``record-session --task pick_place --episodes N``) unless
``--recordings DIR`` names one, then converts it repeatedly into fresh dataset roots with the
process pinned to one CPU. The real-time factor is the recorded duration of the converted
episodes divided by the wall time of the whole conversion (``convert_sessions``: reading,
resampling, LeRobot's writer, ``finalize()``, the rename into place), median of the repeats;
LeRobot's import (once per process) is reported apart. The stages are timed on their own too:
reading + resampling without writing, and the conversion with LeRobot's image-embedding pass
left on (what LeRobot does by default; see conversions/lerobot_io.py). Target: ≥ 100× real time.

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
        rec = read_episode(f, controller=False, logs=False, data=data, info=info)
        dyn, _ = episode_dynamics(rec)
        pieces += build_pieces(rec, ResampleConfig(fps=50), dyn).pieces
    return time.perf_counter() - t0, pieces


def write_only(pieces: list, root: Path) -> float:
    """s for LeRobot alone to write these pieces: create, save_episode each, finalize."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from conversions.features import ROBOT_TYPE, dataset_features, task_prompt
    from conversions.lerobot_io import (
        VIDEO_BACKEND,
        episode_buffer,
        quiet_lerobot,
        skip_image_embedding,
    )

    features = dataset_features()
    prompt = task_prompt("pick_place")
    with quiet_lerobot(), skip_image_embedding(features):
        t0 = time.perf_counter()
        ds = LeRobotDataset.create(
            "local/bench", fps=50, features=features, root=root, robot_type=ROBOT_TYPE,
            use_videos=False, video_backend=VIDEO_BACKEND,
        )  # fmt: skip
        try:
            for p in pieces:
                buf = episode_buffer(ds.meta.features, p.frames, prompt, ds.meta.total_episodes, 50)
                ds.save_episode(episode_data=buf)
        finally:
            ds.finalize()
        return time.perf_counter() - t0


def convert(src: Path, root: Path, fast_write: bool = True):
    from conversions.dataset import ConvertConfig, convert_sessions

    if root.exists():
        shutil.rmtree(root)
    t0 = time.perf_counter()
    report = convert_sessions(
        [src],
        ConvertConfig(root=root, repo_id="local/bench", progress=False, fast_write=fast_write),
    )
    return time.perf_counter() - t0, report


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--recordings", type=Path, default=None, help="reuse this session folder")
    p.add_argument("--no-write", action="store_true", help="print only, leave docs alone")
    args = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    work = Path(tempfile.mkdtemp(prefix="bench_conversion_"))
    try:
        src = args.recordings
        if src is None:
            src = work / "recordings"
            print(f"recording {args.episodes} pick_place episodes …", flush=True)
            record(src, args.episodes)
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
        slow_wall, _ = convert(src, work / "slow", fast_write=False)
        recorded = report.recorded_s
        wall = float(np.median(walls))
        read = float(np.median(reads))
        write = float(np.median(writes))
        frames = sum(a["frames"] for a in report.added)
        rtf = recorded / wall
        n_ep = len(report.added)
        rows = [
            ("whole conversion (`convert_sessions`)", walls),
            ("of which: reading + resampling, no writing", reads),
            ("of which: LeRobot writing the same frames alone", writes),
            ("whole conversion with LeRobot's add_frame + embedding pass", [slow_wall]),
        ]
        table = "\n".join(
            f"| {name} | {1000 * np.median(v):.0f} | {1000 * min(v):.0f} | "
            f"{1000 * np.median(v) / n_ep:.0f} | {recorded / np.median(v):.0f}× | "
            f"{recorded / min(v):.0f}× |"
            for name, v in rows
        )
        verdict = "met" if rtf >= TARGET else "missed"
        body = f"""## Conversion: MCAP episodes → LeRobot dataset

Machine: {machine()}; pinned to CPU {cpu}. Command: \
`python benchmarks/bench_conversion.py --episodes {args.episodes} --repeats {args.repeats}`.

{n_ep} recorded pick_place episodes ({recorded:.1f} s, {frames} frames at 50 fps) converted \
into a fresh dataset {args.repeats} times (median and best wall time). Real-time factor = \
recorded seconds / wall seconds. LeRobot's import ({import_s:.1f} s, once per process) is not \
included. Load average at the start: {load:.1f} (2 cores, shared with other jobs). Target \
≥ {TARGET:.0f}× real time on one core: **{verdict}** ({rtf:.0f}× median, \
{recorded / min(walls):.0f}× best).

{HEAD}
{table}

Reading: {"the target is met" if rtf >= TARGET else "the target is missed"}, and LeRobot's \
writer sets the pace. Given the frames already in memory, LeRobot alone writes them at \
{recorded / write:.0f}× real time here ({1000 * write / n_ep:.0f} ms per \
{recorded / n_ep:.1f} s episode): `save_episode` turns every row into Python objects in \
`datasets.Dataset.from_dict`, computes per-episode statistics (quantiles and histograms of \
every dimension), looks the task up once per frame and writes parquet. Our side (chunk scan of \
the MCAP, protobuf decoding, numpy resampling) runs at {recorded / read:.0f}×. Already \
applied: one `save_episode(episode_data=...)` per episode instead of an `add_frame` per frame, \
and skipping LeRobot's row-by-row image-embedding map for this image-free dataset (same files, \
tested); LeRobot's default path runs at {recorded / slow_wall:.0f}×. Reaching 100× on this \
machine would need a faster writer than LeRobot 0.6.1's (e.g. building the episode's Arrow \
table directly), which would give up writing through LeRobot's own API."""
        print(body)
        if not args.no_write:
            write_section("conversion", body)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

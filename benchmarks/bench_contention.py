"""Throughput with and without a CPU-bound competitor (issue #26 item 8).

Each workload runs as its own process, first on the quiet machine and then beside one
CPU-bound competitor (``python -c "while True: pass"``, started before and stopped by its pid
after); the two alternate ``--reps`` times and each number is the median. The ratio
*with competitor / quiet* is the figure of merit: on 2 cores, losing one core to a competitor
should cost about 2× (ratio ≈ 0.5), not a collapse.

Workloads (each with its thread settings as variants, so the defaults are compared with the
alternatives in the same run):

- ``ppo``: ``finetune-ppo`` from ``models/student`` for ``--iterations`` iterations of 16 slots
  × 64 ticks (median env steps/s of the iterations after the first), with every thread pool
  on the cores, with one thread for the rollout's torch and the update (the defaults) and the
  physics pool on the cores, and with every pool on one thread;
- ``vec``: ``python -m benchmarks.bench_vec_env`` at N = 16 on one task (env steps/s) with the
  batch's default threads and with 1;
- ``evaluate``: ``evaluate --jobs 2`` of ``--episodes`` ``ik`` door episodes at 30 N (episodes
  per second of wall time).

``--env KEY=VALUE`` adds a variant of every workload with that environment variable set
(e.g. ``OMP_WAIT_POLICY=PASSIVE``).

    uv run python -m benchmarks.bench_contention [--reps 3] [--workloads ppo vec evaluate]
        [--env OMP_WAIT_POLICY=PASSIVE] [--write]

``--write`` replaces this benchmark's section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine, write_section

SECTION = "contention"
REPO = Path(__file__).resolve().parents[1]


def _competitor() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def _run(cmd: list[str], env: dict[str, str], timeout: float) -> tuple[str, float]:
    t0 = time.perf_counter()
    r = subprocess.run(
        cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=timeout, check=False
    )
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr[-800:]}")
    return r.stdout, wall


def ppo(threads: str, env: dict[str, str], args: argparse.Namespace) -> float:
    """``finetune-ppo`` from ``models/student`` (16 slots × 64 ticks an iteration, no
    randomisation): the median env steps/s of its iterations after the first. ``threads``:
    ``T/U/P`` = rollout torch threads / update threads / physics threads, each a number,
    ``cores`` (None: the cores this process may use) or ``default`` (the config's default)."""
    flags: list[str] = []
    names = ("torch_threads", "update_threads", "env.physics_threads")
    for name, v in zip(names, threads.split("/"), strict=True):
        if v != "default":
            flags += ["--set", f"{name}={'null' if v == 'cores' else v}"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [str(Path(sys.executable).with_name("finetune-ppo")), "--policy", "models/student"]
        cmd += ["--out", str(out), "--steps", str(1024 * args.iterations), "--num-envs", "16"]
        cmd += ["--steps-per-env", "64", "--quiet", "--set", "env.randomization=false"]
        cmd += ["--checkpoint-every", "1000", *flags]
        _run(cmd, env, 1800)
        log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
        return statistics.median(r["steps_per_s"] for r in log[1:] or log)


def vec(threads: str, env: dict[str, str], args: argparse.Namespace) -> float:
    """Batched env steps/s at N = 16 on pick_place (bench_vec_env's median of its blocks);
    ``threads``: the batch's threads, a number or ``cores`` (its default)."""
    cmd = [sys.executable, "-m", "benchmarks.bench_vec_env", "--tasks", "pick_place"]
    cmd += ["--ns", "16", "--reps", "3"] + ([] if threads == "cores" else ["--threads", threads])
    stdout, _ = _run(cmd, env, 1800)
    row = next(line for line in stdout.splitlines() if line.startswith("pick_place | 16 |"))
    return float(row.split("|")[2].replace(",", ""))


def evaluate(jobs: str, env: dict[str, str], args: argparse.Namespace) -> float:
    """Episodes per second of ``evaluate --jobs JOBS`` (ik, door and bimanual_insert, 30 N)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(Path(sys.executable).with_name("evaluate"))]
        cmd += ["--controller", "ik", "--task", "door", "bimanual_insert", "--force", "30"]
        cmd += ["--episodes", str(args.episodes), "--jobs", jobs, "--no-progress"]
        cmd += ["--out", str(Path(tmp) / "e")]
        _, wall = _run(cmd, env, 1800)
    return 2 * args.episodes / wall


WORKLOADS = {
    "ppo": (ppo, "threads", ("cores/cores/cores", "1/1/cores", "1/1/1"), "env steps/s"),
    "vec": (vec, "threads", ("cores", "1"), "env steps/s"),
    "evaluate": (evaluate, "jobs", ("2",), "episodes/s"),
}
"""name → (function(setting, env, args), what the setting is, settings measured, unit)."""


def measure(name: str, threads: str, extra: dict[str, str], args) -> tuple[float, float]:
    """(quiet, with one competitor): medians of ``args.reps`` alternating runs."""
    fn, what = WORKLOADS[name][:2]
    env = {**os.environ, **extra}
    quiet, busy = [], []
    for _ in range(args.reps):
        quiet.append(fn(threads, env, args))
        comp = _competitor()
        try:
            time.sleep(0.5)
            busy.append(fn(threads, env, args))
        finally:
            comp.kill()
            comp.wait()
        tag = f"{name} {what}={threads} {extra or ''}"
        print(f"{tag}: quiet {quiet[-1]:.1f}, beside a competitor {busy[-1]:.1f}", flush=True)
    return statistics.median(quiet), statistics.median(busy)


def _kv(text: str) -> tuple[str, str]:
    if not re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", text):
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    k, v = text.split("=", 1)
    return k, v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--workloads", nargs="+", default=list(WORKLOADS), choices=list(WORKLOADS))
    ap.add_argument("--reps", type=int, default=3, help="alternating quiet/busy pairs (median)")
    ap.add_argument("--iterations", type=int, default=8, help="PPO iterations per run")
    ap.add_argument("--episodes", type=int, default=4, help="evaluate episodes per task")
    ap.add_argument("--env", type=_kv, action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--write", action="store_true", help="write docs/benchmarks.md section")
    args = ap.parse_args(argv)
    variants = [{}] + [dict([kv]) for kv in args.env]
    rows = []
    for name in args.workloads:
        _, what, settings, unit = WORKLOADS[name]
        for threads in settings:
            for extra in variants:
                q, b = measure(name, threads, extra, args)
                setting = f"{what} {threads}" + "".join(f", {k}={v}" for k, v in extra.items())
                rows.append(f"| {name} | {setting} | {q:,.1f} | {b:,.1f} | {b / q:.2f} | {unit} |")
    table = "\n".join(
        [
            "| workload | setting | quiet | 1 competitor | ratio | unit |",
            "|---|---|---|---|---|---|",
        ]
        + rows
    )
    print(table)
    if args.write:
        write_section(
            SECTION,
            f"""## Throughput beside a CPU-bound competitor (`benchmarks/bench_contention.py`)

Machine: {machine()}. Each workload alone, then beside one `while True: pass` process, alternating
{args.reps} times (medians). Ratio = with competitor ÷ quiet; on 2 cores ≈ 0.5 is the fair
share.

{table}
""",
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Shared helpers for benchmarks: machine description, pinning, and writing docs/benchmarks.md."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
from pathlib import Path

import mujoco
import numpy as np

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"


def pin_one_core() -> int | None:
    """Pin this process to one CPU (the last one) so numbers are per core; returns it."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return cpus[-1]
    except (AttributeError, OSError):
        return None


def machine() -> str:
    """One line describing the machine the numbers come from."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass

    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"MuJoCo {mujoco.__version__}, {platform.system()} {platform.release()}, "
        f"{_dt.date.today().isoformat()}"
    )


def stats_us(samples_s: list[float] | np.ndarray) -> dict[str, float]:
    """Median, p99 and mean of durations given in seconds, in µs."""
    a = np.asarray(samples_s) * 1e6
    return {
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "mean_us": float(a.mean()),
        "n": int(a.size),
    }


def write_section(name: str, body: str) -> None:
    """Replace (or append) the section delimited by ``<!-- name:start -->``/``<!-- name:end -->``
    in docs/benchmarks.md, leaving the other sections alone."""
    DOC.parent.mkdir(parents=True, exist_ok=True)
    header = "# Benchmarks\n\nEach section names the machine it ran on.\n"
    text = DOC.read_text() if DOC.exists() else header
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    block = f"{start}\n{body.rstrip()}\n{end}"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    DOC.write_text(text)

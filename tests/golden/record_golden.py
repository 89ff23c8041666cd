"""Record the golden traces of today's tick into ``tests/fixtures/golden/`` (issue #24 item 2).

    uv run --locked python tests/golden/record_golden.py --reason "why they moved"

Runs every case of :data:`golden_trace.CASES` twice through the per-episode loop (the two runs
must agree bit for bit, else nothing is written) and once through ``record-session``, then
writes one ``<case>.npz`` per case and ``manifest.json``: the commit the code was at, the
reason, the machine, what each array is (units, shapes), each case's seed, summary, per-field
SHA-256 over every tick and the recording's per-topic digests. A re-recorded trace names the
change that moved it (``--reason``; docs/design.md § Golden traces).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import golden_trace as gt

ROOT = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.strip()


def _commit() -> dict:
    """The commit the traces come from, and whether the tree had uncommitted changes to code
    (anything but the fixtures themselves)."""
    dirty = [
        line
        for line in _git("status", "--porcelain").splitlines()
        if "tests/fixtures/golden/" not in line
    ]
    return {"commit": _git("rev-parse", "HEAD"), "uncommitted_changes": dirty}


def _cpu() -> dict:
    """The CPU model and a digest of its flags (a policy's int8 kernel is built with
    ``-march=native``, so its arithmetic may follow the CPU)."""
    info: dict = {"model": platform.processor() or None, "flags_sha256": None}
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8")
    except OSError:
        return info
    for line in text.splitlines():
        key, _, value = (part.strip() for part in line.partition(":"))
        if key == "model name":
            info["model"] = value
        elif key == "flags" and info["flags_sha256"] is None:
            info["flags_sha256"] = hashlib.sha256(value.encode()).hexdigest()
    return info


def record_case(case: gt.Case, out: Path, scratch: Path) -> dict:
    """Record one case into ``out``; its manifest entry. Raises RuntimeError when two runs of
    the per-episode loop differ, or the recorded ticks differ from the loop's."""
    trace = gt.per_episode_trace(case)
    again = gt.per_episode_trace(case)
    want = gt.digests(trace.arrays)
    if gt.digests(again.arrays) != want:
        where = gt.first_difference(gt.fixture_arrays(trace), again.arrays)
        raise RuntimeError(f"{case.slug}: two runs of the same seed differ ({where})")
    mcap = gt.record_session_mcap(case, scratch / case.slug)
    ticks = gt.mcap_tick_digests(mcap)
    moved = sorted(k for k, v in ticks.items() if v != want[k])
    if moved:
        raise RuntimeError(f"{case.slug}: record-session's ticks differ from the loop's: {moved}")
    gt.write_fixture(out / f"{case.slug}.npz", trace)
    return {
        "file": f"{case.slug}.npz",
        "task": case.task,
        "controller": case.controller,
        "force_n": case.force_n,
        "seed": case.seed,
        "inference_dtype": trace.inference_dtype,
        **trace.summary(),
        "stored_rows": int(gt.stored_rows(trace.ticks).size),
        "digests": want,
        "mcap": {"ticks": sorted(ticks), "topics": gt.mcap_topic_digests(mcap)},
    }


def manifest_head(reason: str) -> dict:
    from teleop_data.evaluation import machine_info

    return {
        "about": (
            "Golden traces of the teleop tick (issue #24 item 2): one episode per case, run as "
            "`evaluate` runs it (tests/golden/golden_trace.py), and recorded by record-session."
        ),
        "rerecord": "uv run --locked python tests/golden/record_golden.py --reason TEXT",
        "reason": reason,
        **_commit(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {**machine_info(), "cpu": _cpu()},
        "rows": {
            "dense_ticks": gt.DENSE_TICKS,
            "stride": gt.STRIDE,
            "rule": (
                "each .npz holds `rows` (tick indices: 0 … dense_ticks − 1, every stride-th "
                "tick after, the last tick), the value fields at those rows and the flag "
                "fields at every tick; `digests` are SHA-256 of each field over every tick "
                "(golden_trace.digest: dtype, shape, C-order bytes)"
            ),
        },
        "fields": {
            k: {"dtype": d, "per_tick_shape": list(s), "units": u, "doc": doc}
            | ({"stored": "every tick"} if k in gt.FLAG_FIELDS else {"stored": "rows"})
            for k, (d, s, u, doc) in gt.FIELDS.items()
        },
        "mcap": {
            "skipped_topics": list(gt.MCAP_SKIPPED_TOPICS),
            "digest": (
                "per topic: [count, SHA-256 over its messages in sequence order, each as 8 "
                "bytes of (log_time − the first /teleop/tick log_time) little-endian, 8 bytes "
                "of payload length, the payload]"
            ),
            "ticks": "the fields whose digest the decoded /teleop/tick reproduces",
        },
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reason", required=True, help="the change that moved the traces")
    p.add_argument("--out", type=Path, default=gt.FIXTURES, help="fixture folder")
    p.add_argument("--only", nargs="*", default=None, help="case slugs to record (default all)")
    args = p.parse_args(argv)
    valid = [c.slug for c in gt.CASES]
    unknown = [s for s in args.only or () if s not in valid]
    if unknown:
        p.error(f"--only: unknown case {unknown[0]!r}; valid: {', '.join(valid)}")
    args.out.mkdir(parents=True, exist_ok=True)
    manifest = manifest_head(args.reason)
    old = {}
    if args.only and (args.out / "manifest.json").is_file():
        old = {c["file"]: c for c in json.loads((args.out / "manifest.json").read_text())["cases"]}
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in gt.CASES:
            if args.only and case.slug not in args.only:
                cases.append(old[f"{case.slug}.npz"])
                continue
            entry = record_case(case, args.out, Path(tmp))
            # each case names the change it was recorded for (--only keeps the others')
            entry["recorded"] = {"commit": manifest["commit"], "reason": args.reason}
            print(f"{case.slug}: {entry['ticks']} ticks, success {entry['success']}", flush=True)
            cases.append(entry)
    manifest["cases"] = cases
    text = json.dumps(manifest, indent=1, sort_keys=False) + "\n"
    (args.out / "manifest.json").write_text(text, encoding="utf-8")
    size = sum(f.stat().st_size for f in args.out.glob("*.npz"))
    print(f"wrote {len(cases)} cases to {args.out} ({size / 1024:.0f} KiB of .npz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Helpers for the conversion tests: recording sessions with the real recorder (its CLI, in a
subprocess: the converter never imports ``recorders``) and editing copies of episode files."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
REPO_ID = "local/g1_teleop_test"
CONTROL_PERIOD_NS = 20_000_000

TICK_TOPICS = (
    "/teleop/tick",
    "/teleop/command",
    "/teleop/wrench",
    "/teleop/safety",
    "/tf",
    "/ik/left/target",
    "/ik/right/target",
)
"""Topics the recorder writes once per tick, stamped with the tick's sim time."""


def env() -> dict[str, str]:
    e = dict(os.environ)
    e.setdefault("HF_HUB_OFFLINE", "1")
    e.setdefault("MUJOCO_GL", "egl")
    return e


def record(out: Path, episodes: int = 1, seed: int = 0, *args: str, timeout: float = 600) -> Path:
    """Run ``record-session`` (scripted operator, IK+PD) into ``out``; returns ``out``."""
    cmd = [
        str(BIN / "record-session"),
        "--episodes",
        str(episodes),
        "--seed",
        str(seed),
        "--out",
        str(out),
        "--status-interval",
        "30",
        *args,
    ]
    r = subprocess.run(cmd, cwd=REPO, env=env(), capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"record-session failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return out


def rewrite_mcap(
    src: Path,
    dst: Path,
    *,
    drop_ticks: Callable[[int], bool] | None = None,
    metadata: dict[str, dict[str, str]] | None = None,
    edit: Callable[[str, bytes], bytes] | None = None,
    message_index: bool = True,
) -> Path:
    """Copy the episode file ``src`` to ``dst`` (same records, re-chunked), leaving out every
    per-tick message of the ticks where ``drop_ticks(tick)`` is true (as the recorder does when
    its queue is full), replacing each message's bytes by ``edit(topic, data)``, updating the
    named metadata records with ``metadata``, and without message indexes unless
    ``message_index``."""
    metadata = metadata or {}
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
        meta = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        atts = list(reader.iter_attachments())
        msgs = list(reader.iter_messages(log_time_order=False))
    log0 = min(m.log_time for _, _, m in msgs)  # log_time = sim time (ns) + this
    with open(dst, "wb") as out:
        index = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
        w = Writer(out, compression=CompressionType.ZSTD, index_types=index)
        w.start(profile=header.profile, library=header.library)
        sids = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        cids = {
            cid: w.register_channel(
                c.topic, c.message_encoding, sids[c.schema_id], dict(c.metadata)
            )
            for cid, c in summary.channels.items()
        }
        for a in atts:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, channel, m in msgs:
            if drop_ticks is not None and channel.topic in TICK_TOPICS:
                if drop_ticks(int(round((m.log_time - log0) / CONTROL_PERIOD_NS))):
                    continue
            data = m.data if edit is None else edit(channel.topic, m.data)
            w.add_message(cids[channel.id], m.log_time, data, m.publish_time, m.sequence)
        names = {n for n, _ in meta}
        for name, rec in meta:
            w.add_metadata(name, {**rec, **metadata.get(name, {})})
        for name, rec in metadata.items():
            if name not in names:
                w.add_metadata(name, rec)
        w.finish()
    return dst


def assert_same_schema(a, b, what: str) -> None:
    """Two Arrow tables have the same fields and the same ``huggingface`` features metadata
    (its ``fingerprint``, a hash ``datasets`` keeps for its cache, is left out)."""
    import json

    assert a.schema.equals(b.schema, check_metadata=False), what

    def features(t) -> dict:
        meta = json.loads((t.schema.metadata or {}).get(b"huggingface", b"{}"))
        meta.pop("fingerprint", None)
        return meta

    assert features(a) == features(b), what


def dataset_files(root: Path) -> dict[str, object]:
    """Every file of a dataset by relative path: parquet files as Arrow tables, others as bytes."""
    import pyarrow.parquet as pq

    return {
        str(p.relative_to(root)): pq.read_table(p) if p.suffix == ".parquet" else p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def assert_equivalent_datasets(a: Path, b: Path, stats_atol: float = 0.0) -> None:
    """The datasets at ``a`` and ``b`` hold the same files: parquet tables with the same fields,
    features metadata (see :func:`assert_same_schema`) and values; ``stats.json`` with the same
    features and statistics, equal to rtol 1e-9 (and ``stats_atol``); other JSON files equal
    once parsed; anything else byte for byte."""
    import json

    import numpy as np

    fa, fb = dataset_files(a), dataset_files(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        if k.endswith(".parquet"):
            assert_same_schema(fa[k], fb[k], k)
            assert fa[k].equals(fb[k]), k
        elif k.endswith("stats.json"):
            sa, sb = json.loads(fa[k]), json.loads(fb[k])
            assert sa.keys() == sb.keys()
            for feat in sa:
                assert sa[feat].keys() == sb[feat].keys(), feat
                for stat in sa[feat]:
                    np.testing.assert_allclose(
                        sa[feat][stat], sb[feat][stat], rtol=1e-9, atol=stats_atol, err_msg=feat
                    )
        elif k.endswith(".json"):
            assert json.loads(fa[k]) == json.loads(fb[k]), k
        else:
            assert fa[k] == fb[k], k

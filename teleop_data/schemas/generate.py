"""Regenerate (or check) the protobuf Python modules of ``teleop.v1`` from the ``.proto`` sources.

    python -m teleop_data.schemas.generate          # rewrite teleop/v1/*_pb2.py(i)
    python -m teleop_data.schemas.generate --check  # exit 1 if they differ from the sources

First the ``ControlTick`` message of ``teleop.proto`` is rewritten from the tick table
(:data:`teleop_data.schemas.tick.TICK_FIELDS`, between its ``BEGIN/END GENERATED`` lines), then
protoc runs on the sources.

Needs the dev dependency ``grpcio-tools`` (it ships ``protoc`` as ``grpc_tools.protoc``). The
generated files are committed, so users of the package never need protoc.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

SCHEMA_ROOT = Path(__file__).resolve().parent
"""The protoc include root: ``.proto`` paths below it are their import names (``teleop/v1/…``)."""
GENERATED_SUFFIXES = ("_pb2.py", "_pb2.pyi")
TELEOP_PROTO = SCHEMA_ROOT / "teleop" / "v1" / "teleop.proto"
BEGIN_TICK = "// BEGIN GENERATED from teleop_data/schemas/tick.py"
END_TICK = "// END GENERATED\n"


def proto_text(current: str) -> str:
    """``current`` (teleop.proto's text) with its ControlTick block written from the table."""
    from teleop_data.schemas.tick import CONTROL_TICK

    a = current.find(BEGIN_TICK)
    b = current.find(END_TICK, a)
    if a < 0 or b < 0:
        raise RuntimeError(
            f"{TELEOP_PROTO.name} has no `{BEGIN_TICK}` … `{END_TICK.strip()}` block; restore it"
        )
    head = current[a : current.index("\n", a) + 1]
    return current[:a] + head + CONTROL_TICK.proto_message() + current[b:]


def write_proto() -> bool:
    """Rewrite teleop.proto's ControlTick block from the table; True if it changed."""
    old = TELEOP_PROTO.read_text(encoding="utf-8")
    new = proto_text(old)
    if new != old:
        TELEOP_PROTO.write_text(new, encoding="utf-8")
    return new != old


def proto_sources() -> list[Path]:
    """All ``.proto`` files under :data:`SCHEMA_ROOT`, sorted."""
    return sorted(SCHEMA_ROOT.rglob("*.proto"))


def generate(out_dir: Path) -> list[Path]:
    """Run protoc on every source into ``out_dir`` (same relative layout); returns the files.
    (The sources as they are: :func:`write_proto` first brings teleop.proto up to date.)"""
    try:
        from grpc_tools import protoc
    except ImportError as e:
        raise RuntimeError(
            "grpc_tools is missing: install the dev dependencies (`uv sync`) to regenerate"
        ) from e
    out_dir.mkdir(parents=True, exist_ok=True)
    rel = [str(p.relative_to(SCHEMA_ROOT)) for p in proto_sources()]
    args = [
        "grpc_tools.protoc",
        f"-I{SCHEMA_ROOT}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        *rel,
    ]
    rc = protoc.main(args)
    if rc != 0:
        raise RuntimeError(f"protoc failed with exit status {rc}: {' '.join(args)}")
    return sorted(p for p in out_dir.rglob("*") if p.name.endswith(GENERATED_SUFFIXES))


def stale_files() -> list[str]:
    """Generated files that differ from (or are missing next to) their ``.proto`` sources, and
    teleop.proto itself when its ControlTick block differs from the tick table."""
    text = TELEOP_PROTO.read_text(encoding="utf-8")
    if proto_text(text) != text:
        return [str(TELEOP_PROTO.relative_to(SCHEMA_ROOT))]
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(Path(tmp))
        bad = []
        for f in fresh:
            rel = f.relative_to(tmp)
            committed = SCHEMA_ROOT / rel
            if not committed.is_file() or committed.read_bytes() != f.read_bytes():
                bad.append(str(rel))
        return bad


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop_data.schemas.generate", description=__doc__)
    p.add_argument("--check", action="store_true", help="only check; exit 1 when stale")
    args = p.parse_args(argv)
    if args.check:
        bad = stale_files()
        if bad:
            print(
                "stale generated protobuf modules: " + ", ".join(bad) + "; run "
                "`python -m teleop_data.schemas.generate`",
                file=sys.stderr,
            )
            return 1
        print("generated protobuf modules are up to date")
        return 0
    if write_proto():
        print(f"{TELEOP_PROTO.relative_to(SCHEMA_ROOT)}: ControlTick rewritten from the tick table")
    for f in generate(SCHEMA_ROOT):
        print(f.relative_to(SCHEMA_ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())

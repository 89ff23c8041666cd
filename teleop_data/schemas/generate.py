"""Regenerate (or check) the protobuf Python modules of ``teleop.v1`` from the ``.proto`` sources.

    python -m teleop_data.schemas.generate          # rewrite teleop/v1/*_pb2.py(i)
    python -m teleop_data.schemas.generate --check  # exit 1 if they differ from the sources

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


def proto_sources() -> list[Path]:
    """All ``.proto`` files under :data:`SCHEMA_ROOT`, sorted."""
    return sorted(SCHEMA_ROOT.rglob("*.proto"))


def generate(out_dir: Path) -> list[Path]:
    """Run protoc on every source into ``out_dir`` (same relative layout); returns the files."""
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
    """Generated files that differ from (or are missing next to) their ``.proto`` sources."""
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
    for f in generate(SCHEMA_ROOT):
        print(f.relative_to(SCHEMA_ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())

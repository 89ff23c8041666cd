"""List the functions longer than a limit (default 80 lines) in the project's packages.

    uv run python scripts/long_functions.py                 # every package (PACKAGES)
    uv run python scripts/long_functions.py --limit 60 recorders

Lines are counted from the ``def`` line (decorators excluded) to the function's last line,
docstring and comments included. A function may stay long with a stated reason: a comment
``# long: <reason>`` on its ``def`` line or the line above (the scan lists it apart). Exits 1
when an unexplained one is found (``tests/test_function_length.py`` runs it).
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (
    "teleop_data",
    "recorders",
    "conversions",
    "policies",
    "finetune",
    "reporting",
    "benchmarks",
    "scripts",
)
"""Every package of the project (the policy plugin's sources under ``policies/`` included)."""
REASON_TAG = "# long:"


@dataclass(frozen=True)
class LongFunction:
    path: str
    line: int
    name: str
    lines: int
    reason: str | None

    def describe(self) -> str:
        why = f"  ({self.reason})" if self.reason else ""
        return f"{self.path}:{self.line} {self.name}: {self.lines} lines{why}"


def _reason(src: list[str], line: int) -> str | None:
    for text in (src[line - 1], src[line - 2] if line >= 2 else ""):
        if REASON_TAG in text:
            return text.split(REASON_TAG, 1)[1].strip() or None
    return None


def scan(packages=PACKAGES, limit: int = 80, root: Path = ROOT) -> list[LongFunction]:
    """Every function (methods and nested ones included) over ``limit`` lines."""
    out = []
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            text = path.read_text(encoding="utf-8")
            src = text.splitlines()
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = node.end_lineno - node.lineno + 1
                    if n > limit:
                        rel = str(path.relative_to(root))
                        qual = node.name
                        out.append(
                            LongFunction(rel, node.lineno, qual, n, _reason(src, node.lineno))
                        )
    return sorted(out, key=lambda f: (f.path, f.line))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("packages", nargs="*", default=list(PACKAGES))
    p.add_argument("--limit", type=int, default=80, help="lines (default: 80)")
    args = p.parse_args(argv)
    found = scan(args.packages, args.limit)
    for f in found:
        print(f.describe())
    bad = [f for f in found if f.reason is None]
    print(f"{len(found)} function(s) over {args.limit} lines, {len(bad)} without a stated reason")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

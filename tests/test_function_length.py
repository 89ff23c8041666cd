"""No function over 80 lines in any package of the project (``scripts/long_functions.py``'s
PACKAGES: teleop_data, recorders, conversions, policies, finetune, reporting, benchmarks,
scripts) without a stated reason (issues #15, #24), by that script's scan: split a long function
into named steps, or state the reason with a ``# long: <reason>`` comment on its ``def`` line."""

from __future__ import annotations

import subprocess
from pathlib import Path

from script_module import load_script

ROOT = Path(__file__).resolve().parents[1]


def _scan_module():
    return load_script("long_functions")


def test_no_function_over_80_lines_without_a_reason() -> None:
    found = _scan_module().scan()
    unexplained = sorted((f.path, f.name, f.lines) for f in found if f.reason is None)
    assert not unexplained, (
        f"split these into named steps, or state why with `# long: …`: {unexplained}"
    )


def test_the_scan_covers_every_package() -> None:
    """Every top-level folder holding Python sources is scanned (tests/ and docs/ aside)."""
    mod = _scan_module()
    assert _source_folders() - {"tests", "docs"} == set(mod.PACKAGES)


def _source_folders() -> set[str]:
    """Top-level folders with tracked Python files (git's view, so that ignored outputs such as
    an ``outputs/`` scratch script do not count); without git, every folder holding one."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return {
            d.name
            for d in ROOT.iterdir()
            if d.is_dir() and not d.name.startswith(".") and next(d.rglob("*.py"), None)
        }
    return {line.split("/")[0] for line in out.splitlines() if "/" in line}


def test_the_scan_finds_a_long_function(tmp_path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    (pkg / "m.py").write_text(
        f"def long():\n{body}\n\n\ndef short():\n    return 1\n\n\n"
        f"# long: a table\ndef tabled():\n{body}\n",
        encoding="utf-8",
    )
    found = _scan_module().scan(["pkg"], 80, root=tmp_path)
    assert [(f.name, f.lines, f.reason) for f in found] == [
        ("long", 86, None),
        ("tabled", 86, "a table"),
    ]

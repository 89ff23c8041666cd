"""The layering of the packages (issue #24), by ``scripts/import_graph.py``'s AST scan of every
package: no import circle between files (deferred and TYPE_CHECKING imports count), no import
across the layers the wrong way, and no import inside a function except of a heavy or optional
dependency named with its reason (or in a command-line entry point)."""

from __future__ import annotations

from pathlib import Path

from script_module import load_script

ROOT = Path(__file__).resolve().parents[1]


def _graph():
    return load_script("import_graph")


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def test_no_import_circle_between_files() -> None:
    g = _graph()
    assert g.cycles(g.scan()) == [], "move the piece both sides need into a module below them"


def test_no_import_across_the_layers() -> None:
    g = _graph()
    assert g.layer_violations(g.scan()) == []


def test_imports_inside_functions_defer_only_heavy_or_optional_modules() -> None:
    g = _graph()
    assert g.debt_mismatches(g.scan()) == []
    assert all(reason.strip() for reason in (*g.HEAVY.values(), *g.ENTRY_POINTS.values()))


def test_the_scan_covers_the_function_length_packages() -> None:
    assert _graph().PACKAGES == load_script("long_functions").PACKAGES


def test_a_deferred_circle_is_found(tmp_path) -> None:
    """A circle closed by an import inside a function, or under TYPE_CHECKING, still counts;
    so does one through a package's ``__init__``."""
    g = _graph()
    _write(
        tmp_path,
        {
            "teleop_data/__init__.py": "",
            "teleop_data/a.py": "from teleop_data.b import B\n",
            "teleop_data/b.py": "def f():\n    from teleop_data.a import A\n",
            "teleop_data/c.py": "from typing import TYPE_CHECKING\n"
            "if TYPE_CHECKING:\n    from teleop_data.d import D\n",
            "teleop_data/d.py": "from teleop_data import c\n",
            "teleop_data/e.py": "import teleop_data.p.x\n",
            "teleop_data/p/__init__.py": "from teleop_data.e import E\n",
            "teleop_data/p/x.py": "X = 1\n",
        },
    )
    mods = g.scan(["teleop_data"], root=tmp_path)
    assert g.cycles(mods) == [
        ["teleop_data.a", "teleop_data.b"],
        ["teleop_data.c", "teleop_data.d"],
        ["teleop_data.e", "teleop_data.p"],
    ]


def test_layer_and_deferral_findings(tmp_path) -> None:
    """The core importing a stage, two stages importing each other, the plugin importing the
    project, and a light module deferred into a function are each found; a heavy one and a
    project module that imports one are not."""
    g = _graph()
    _write(
        tmp_path,
        {
            "teleop_data/__init__.py": "",
            "teleop_data/core.py": "import reporting.r\n",
            "teleop_data/heavy.py": "import torch\n",
            "reporting/__init__.py": "",
            "reporting/r.py": "import conversions.c\n"
            "def f():\n    import json\n    import torch\n    from teleop_data import heavy\n",
            "conversions/__init__.py": "",
            "conversions/c.py": "X = 1\n",
            "policies/src/lerobot_policy_teleop_lstm/__init__.py": "import teleop_data.core\n",
        },
    )
    mods = g.scan(["teleop_data", "reporting", "conversions", "policies"], root=tmp_path)
    assert g.layer_violations(mods) == [
        "teleop_data.core -> reporting",
        "teleop_data.core -> reporting.r",
        "reporting.r -> conversions",
        "reporting.r -> conversions.c",
        "lerobot_policy_teleop_lstm -> teleop_data",
        "lerobot_policy_teleop_lstm -> teleop_data.core",
    ]
    assert g.light_deferred(mods) == {"reporting/r.py": ["3: json"]}
    assert g.heavy_modules(mods) == {"teleop_data.heavy"}

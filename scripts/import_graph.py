"""The project's module import graph: circles between files, imports across the layers, and
imports deferred into functions.

    uv run python scripts/import_graph.py          # every package (long_functions.PACKAGES)

Every ``import`` of a project module is an edge, wherever it stands: at module level, inside a
function, or under ``if TYPE_CHECKING:`` (a circle hidden that way is still a circle: move the
shared piece down). Importing ``a.b.c`` also runs ``a/__init__.py`` and ``a/b/__init__.py``, so
those are edges too (except a module's own packages).

Layers (docs/design.md § Layering): the core ``teleop_data`` imports no stage; the stages
(``recorders``, ``conversions``, ``finetune``, ``reporting``) import the core and the policy
plugin, never one another; the plugin (``lerobot_policy_teleop_lstm``, ``teleop_lstm_constants``)
imports nothing of the project; ``benchmarks`` and ``scripts`` may import anything, and nothing
imports them.

An import inside a function is allowed only where it defers a heavy or optional dependency
(:data:`HEAVY`, with the reasons), or a project module that imports one at module level (the
scan works that out), or in an entry point (:data:`ENTRY_POINTS`). :data:`DEFERRED_DEBT` counts
the deferred imports of light modules that are still to be hoisted, per file; the test fails
when a file has more, and when it has fewer (then lower the count). Exits 1 on any finding
(``tests/test_layering.py`` runs the same checks).
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "scripts") not in sys.path:  # loaded by file path (the tests), not run as a script
    sys.path.insert(0, str(ROOT / "scripts"))
from long_functions import PACKAGES  # noqa: E402  (one list of the packages, the length check's)

PLUGIN_SRC = "policies/src"
"""The plugin's import root: its modules are named from here (``lerobot_policy_teleop_lstm``)."""

CORE = "teleop_data"
STAGES = ("recorders", "conversions", "finetune", "reporting")
PLUGIN = ("lerobot_policy_teleop_lstm", "teleop_lstm_constants")
TOOLS = ("benchmarks", "scripts")

HEAVY: dict[str, str] = {
    "torch": "~1 s to import; only the policy and fine-tuning paths need it",
    "lerobot": "~2–3 s to import (torch, datasets, HF hub); datasets and checkpoints only",
    "datasets": "HF datasets (pyarrow, fsspec): dataset reading only",
    "pyarrow": "the dataset writer only",
    "safetensors": "checkpoint checks only",
    "rerun": "the viewer's SDK: inspect-episode and report episode only",
    "matplotlib": "figures only",
    "mink": "IK (with qpsolvers): the IK controllers only",
    "qpsolvers": "IK's solvers (imported by mink)",
    "numba": "the batched env's compiled kernels only",
    "cryptography": "the WebXR certificate only",
    "websockets": "the WebXR server only",
    "cyclonedds": "the DDS robot link only",
    "ray": "optional extra (uv sync --extra ray): the Ray rollout backend only",
    "mujoco.viewer": "needs a display: --viewer only",
    "mujoco_menagerie": "locates the robot model; offline runs use MENAGERIE_ROOT instead",
    "zstandard": "an MCAP compression codec, needed only for files that use it",
    "lz4": "an MCAP compression codec, needed only for files that use it",
    "grpc_tools": "dev dependency: regenerating the protobuf code only",
    "termios": "POSIX-only: terminal keys",
    "tty": "POSIX-only: terminal keys",
    "resource": "POSIX-only: the file-descriptor limit",
    "_posixshmem": "POSIX-only: shared-memory clean-up",
}
"""Third-party (or platform) modules that may be imported inside a function, with the reason."""

DEFERRED_PROJECT: dict[str, str] = {
    "teleop_data.schemas.teleop": "protoc output that schemas/generate.py regenerates from "
    "schemas/tick.py: imported on use, so a stale or missing file never stops its own "
    "regeneration",
}
"""Project modules that may be imported inside a function, with the reason."""

ENTRY_POINTS: dict[str, str] = {
    "recorders/cli.py": "record/recover/replay-session: --help and argument errors answer "
    "before the stage (MuJoCo, the writer) is loaded",
    "conversions/cli.py": "convert-sessions/inspect-episode: arguments are checked before "
    "LeRobot is loaded",
    "finetune/cli.py": "finetune-ppo: arguments are checked before torch is loaded",
    "reporting/cli.py": "report: each subcommand loads only what it draws",
    "teleop_data/cli/evaluate.py": "evaluate: arguments are checked before any controller loads",
    "teleop_data/cli/sim_robot.py": "sim-robot: arguments are checked before DDS loads",
    "teleop_data/schemas/generate.py": "regenerates the protobuf code: loads the table on use",
}
"""Command-line entry points, which defer their stage so that they answer fast."""

DEFERRED_DEBT: dict[str, int] = {}
"""File → deferred imports of light modules still to be hoisted (none left; a file listed here
with a count must match it exactly, so the list only shrinks)."""


@dataclass
class Module:
    name: str
    path: str
    package: bool
    top: set[str] = field(default_factory=set)  # imported at module level (TYPE_CHECKING aside)
    edges: set[str] = field(default_factory=set)  # every project module it imports
    deferred: list[tuple[int, list[str]]] = field(default_factory=list)  # (line, names)


def module_name(rel: Path) -> str:
    """``teleop_data/sim.py`` → ``teleop_data.sim``; the plugin's from its import root."""
    parts = list(rel.with_suffix("").parts)
    if rel.as_posix().startswith(PLUGIN_SRC + "/"):
        parts = parts[2:]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _names(node: ast.Import | ast.ImportFrom, m: Module) -> list[str]:
    """What an import statement names: the module, then ``module.name`` per imported name."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    mod = node.module or ""
    if node.level:
        base = m.name.split(".") if m.package else m.name.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        mod = ".".join([*base, *([node.module] if node.module else [])])
    return [mod, *(f"{mod}.{a.name}" for a in node.names)]


def _walk(m: Module, node: ast.AST, in_function: bool, type_only: bool) -> None:
    for child in ast.iter_child_nodes(node):
        fn = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
        tc = type_only or (isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test))
        if isinstance(child, ast.Import | ast.ImportFrom):
            names = _names(child, m)
            if fn:
                m.deferred.append((child.lineno, names))
            elif not tc:
                m.top.update(names)
            m.edges.update(names)  # resolved to project modules in scan()
        _walk(m, child, fn, tc)


def scan(packages=PACKAGES, root: Path = ROOT) -> dict[str, Module]:
    """Every module of ``packages`` with its imports (edges resolved to project modules)."""
    mods: dict[str, Module] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            if path.name.endswith("_pb2.py"):
                continue
            rel = path.relative_to(root)
            m = Module(module_name(rel), rel.as_posix(), path.name == "__init__.py")
            _walk(m, ast.parse(path.read_text(encoding="utf-8")), False, False)
            mods[m.name] = m
    for m in mods.values():
        m.edges = {r for n in m.edges if (r := resolve(n, mods)) and r != m.name}
        m.edges |= {a for r in list(m.edges) for a in _ancestors(r, mods) if not _within(m, a)}
    return mods


def resolve(name: str, mods: dict[str, Module]) -> str | None:
    """The project module ``name`` refers to (itself, or the module holding the attribute)."""
    while name:
        if name in mods:
            return name
        name = name.rpartition(".")[0]
    return None


def _ancestors(name: str, mods: dict[str, Module]) -> list[str]:
    parts = name.split(".")
    return [a for i in range(1, len(parts)) if (a := ".".join(parts[:i])) in mods]


def _within(m: Module, package: str) -> bool:
    return m.name == package or m.name.startswith(package + ".")


def cycles(mods: dict[str, Module]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(mods[v].edges):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while (w := stack.pop()) != v:
                comp.append(w)
            comp.append(v)
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(mods) + 100))
    for v in sorted(mods):
        if v not in index:
            visit(v)
    return sorted(out)


def layer(name: str) -> str:
    """``core``, ``stage``, ``plugin`` or ``tool`` of a module name."""
    top = name.split(".")[0]
    if top == CORE:
        return "core"
    if top in STAGES:
        return "stage"
    if top in PLUGIN:
        return "plugin"
    return "tool"


def layer_violations(mods: dict[str, Module]) -> list[str]:
    """``importer -> imported`` for every edge that crosses the layers the wrong way."""
    out = []
    for m in mods.values():
        for e in sorted(m.edges):
            a, b = layer(m.name), layer(e)
            same = m.name.split(".")[0] == e.split(".")[0]
            wrong = (
                (b == "tool" and a != "tool")
                or (a == "plugin" and b != "plugin")
                or (a == "core" and b == "stage")
                or (a == "stage" and b == "stage" and not same)
            )
            if wrong:
                out.append(f"{m.name} -> {e}")
    return out


def _heavy_external(name: str) -> bool:
    return any(name == h or name.startswith(h + ".") for h in (*HEAVY, *DEFERRED_PROJECT))


def heavy_modules(mods: dict[str, Module]) -> set[str]:
    """Project modules whose module-level imports reach a :data:`HEAVY` module."""
    heavy: set[str] = set()
    changed = True
    while changed:  # a fixed point over the module-level imports
        changed = False
        for m in mods.values():
            if m.name in heavy:
                continue
            for n in m.top:
                r = resolve(n, mods)
                if _heavy_external(n) or (r is not None and r != m.name and r in heavy):
                    heavy.add(m.name)
                    changed = True
                    break
    return heavy


def light_deferred(mods: dict[str, Module]) -> dict[str, list[str]]:
    """File → ``line: module`` of each import inside a function that defers neither a heavy
    dependency nor a heavy project module (entry points aside)."""
    heavy = heavy_modules(mods)
    out: dict[str, list[str]] = {}
    for m in mods.values():
        if m.path in ENTRY_POINTS:
            continue
        for line, names in m.deferred:
            targets = [resolve(n, mods) for n in names]
            if any(_heavy_external(n) for n in names) or any(t in heavy for t in targets):
                continue
            out.setdefault(m.path, []).append(f"{line}: {names[0]}")
    return out


def debt_mismatches(mods: dict[str, Module]) -> list[str]:
    """Files whose count of light deferred imports differs from :data:`DEFERRED_DEBT`."""
    found = light_deferred(mods)
    out = []
    for path in sorted(set(found) | set(DEFERRED_DEBT)):
        n, allowed = len(found.get(path, [])), DEFERRED_DEBT.get(path, 0)
        if n > allowed:
            out.append(
                f"{path}: {n} deferred imports of light modules, {allowed} allowed; hoist "
                f"{', '.join(found[path])} to the module's imports (or name a heavy "
                "dependency in HEAVY with the reason)"
            )
        elif n < allowed:
            out.append(f"{path}: {n} deferred imports left, DEFERRED_DEBT says {allowed}: lower it")
    return out


def main(argv: list[str] | None = None) -> int:
    mods = scan()
    problems = [f"import circle: {' ↔ '.join(c)}" for c in cycles(mods)]
    problems += [f"across the layers: {v}" for v in layer_violations(mods)]
    problems += debt_mismatches(mods)
    for p in problems:
        print(p)
    n_def = sum(len(m.deferred) for m in mods.values())
    n_light = sum(len(v) for v in light_deferred(mods).values())
    print(
        f"{len(mods)} modules, {sum(len(m.edges) for m in mods.values())} import edges, "
        f"{n_def} imports inside functions ({n_light} of light modules: DEFERRED_DEBT), "
        f"{len(problems)} problem(s)"
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

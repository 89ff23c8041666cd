"""The comparison report over saved ``evaluate`` JSON: the paper's Table 1 layout, paired
differences against a baseline controller, per-task tables — markdown, regenerated from the JSON
alone (the same JSON gives the same bytes).

Inputs are ``evaluate --out`` files (one file with every controller, or a folder with one file
per controller; :func:`load_cells` reads either, any number of them). A *row* is a controller
label (``LABEL=SPEC`` on the command line, else the spec).

Blocks. *No force* pools every episode of every task at 0 N; *under force* pools every episode at
the forces > 0 N (or those named). Pooled means weigh each episode equally (every cell has the
same number of episodes); intervals are 95 %: Student t on the mean of the per-episode values,
Wilson for the success rate. Paired differences match episodes by (task, force, seed) — the
same scene, operator and force profile under both controllers — and give the mean of the
per-pair differences with its Student t interval (success: percentage points of the per-pair
0/1 differences); an interval that excludes 0 is a difference at the 5 % level.

Generated blocks go between ``<!-- report:begin NAME -->`` and ``<!-- report:end NAME -->`` in a
markdown file (:func:`insert_block`); the text around them is left byte for byte as it was.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from teleop_data.contract import TASKS
from teleop_data.evaluation import format_mean_ci, format_number, format_success
from teleop_data.fileio import FileProblem, read_result
from teleop_data.metrics import mean_ci95, paired_difference, wilson_interval

CLASSICAL_ORDER: tuple[str, ...] = ("ik", "ik_gravity", "ik_dob")
"""Rows come in this order first, then every other label sorted."""

# (per-episode key, column title) of the paper's Table 1 columns.
TABLE1_METRICS: tuple[tuple[str, str], ...] = (
    ("tracking_error_cm", "tracking cm"),
    ("smoothness_rad_s2", "smoothness rad/s²"),
    ("success", "success %"),
    ("torque_nm", "torque N·m"),
)


class ReportError(ValueError):
    """The JSON cannot make a report; the message names the file and what is wrong."""


@dataclass(frozen=True)
class Cell:
    """One (controller, task, force) cell of a saved evaluation."""

    label: str
    controller: str
    task: str
    force_n: float
    seeds: tuple[int, ...]
    episodes: tuple[dict, ...]  # per-episode metrics, "seed" included
    wall_s: float
    source: str  # the file's name (no folders: the report names no machine paths)


@dataclass(frozen=True)
class Results:
    """Every cell read, with what the files say about how they were made."""

    cells: tuple[Cell, ...]
    sources: tuple[dict, ...]  # per file: name, created, machine, operator, wall_s

    def labels(self) -> list[str]:
        """Controller labels in report order (:data:`CLASSICAL_ORDER`, then sorted)."""
        present = {c.label for c in self.cells}
        head = [k for k in CLASSICAL_ORDER if k in present]
        return head + sorted(present - set(head))

    def tasks(self) -> list[str]:
        present = {c.task for c in self.cells}
        return [t for t in TASKS if t in present] + sorted(present - set(TASKS))

    def forces(self) -> list[float]:
        return sorted({c.force_n for c in self.cells})

    def select(self, labels: Sequence[str] | None) -> Results:
        """Only the cells of ``labels`` (all when None); ReportError for a label not present."""
        if labels is None:
            return self
        missing = [x for x in labels if x not in {c.label for c in self.cells}]
        if missing:
            raise ReportError(
                f"no results for controller {missing[0]!r}; present: {', '.join(self.labels())}"
            )
        keep = [c for c in self.cells if c.label in labels]
        return Results(tuple(keep), self.sources)


def _json_files(paths: Iterable[str | Path]) -> list[Path]:
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.json"))
            if not found:
                raise ReportError(f"{p}: a folder without any .json file")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise ReportError(f"{p}: no such file or folder")
    return files


def load_cells(paths: Iterable[str | Path]) -> Results:
    """Read ``evaluate`` JSON files (or folders of them). ReportError for a file that is not an
    evaluation result, or for a (controller, task, force) cell found twice."""
    cells: list[Cell] = []
    sources: list[dict] = []
    seen: dict[tuple[str, str, float], str] = {}
    for f in _json_files(paths):
        try:
            data = read_result(f, "pass only `evaluate --out` results")
        except FileProblem as e:
            raise ReportError(str(e)) from None
        for raw in data["cells"]:
            cell = _cell(f, raw)
            key = (cell.label, cell.task, cell.force_n)
            if key in seen:
                raise ReportError(
                    f"{f}: cell {cell.label} / {cell.task} / {cell.force_n:g} N is also in "
                    f"{seen[key]}; pass each result once"
                )
            seen[key] = f.name
            cells.append(cell)
        sources.append(
            {
                "name": f.name,
                "created": data.get("created"),
                "machine": data.get("machine") or {},
                "operator_overrides": (data.get("config") or {}).get("operator") or {},
                "wall_s": data.get("wall_s"),
            }
        )
    if not cells:
        raise ReportError("no evaluation cells in the given files")
    return Results(tuple(cells), tuple(sources))


def _cell(f: Path, raw: dict) -> Cell:
    try:
        episodes = tuple(raw["per_episode"])
        return Cell(
            label=str(raw.get("label") or raw["controller"]),
            controller=str(raw["controller"]),
            task=str(raw["task"]),
            force_n=float(raw["force_n"]),
            seeds=tuple(int(s) for s in raw["seeds"]),
            episodes=episodes,
            wall_s=float(raw.get("wall_s") or 0.0),
            source=f.name,
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ReportError(f"{f}: a cell lacks {e} (not an `evaluate --out` result?)") from None


# ----------------------------------------------------------------------------- statistics
def _values(cells: Iterable[Cell], key: str) -> list[float]:
    return [_float(ep.get(key)) for c in cells for ep in c.episodes]


def _float(v: object) -> float:
    return float("nan") if v is None else float(v)


def pooled(cells: Sequence[Cell], key: str) -> dict:
    """Mean and 95 % interval of per-episode ``key`` over ``cells`` (Wilson for success)."""
    values = _values(cells, key)
    if key != "success":
        return mean_ci95(values)
    ok = [v for v in values if math.isfinite(v)]
    wins = sum(v > 0.5 for v in ok)
    lo, hi = wilson_interval(wins, len(ok))
    return {"mean": wins / len(ok) if ok else float("nan"), "ci95": [lo, hi], "n": len(ok)}


def paired(cells: Sequence[Cell], base: Sequence[Cell], key: str) -> dict:
    """Paired difference (this − base) of per-episode ``key`` over the episodes both have, matched
    by (task, force, seed). Success in percentage points."""
    ref = {(c.task, c.force_n, ep["seed"]): ep for c in base for ep in c.episodes}
    a: list[float] = []
    b: list[float] = []
    for c in cells:
        for ep in c.episodes:
            other = ref.get((c.task, c.force_n, ep["seed"]))
            if other is not None:
                a.append(_float(ep.get(key)))
                b.append(_float(other.get(key)))
    if key == "success":
        a = [100.0 * x for x in a]
        b = [100.0 * x for x in b]
    return paired_difference(a, b)


def _fmt_metric(stats: dict, key: str) -> str:
    if key == "success":
        return format_success(_finite(stats))
    return format_mean_ci(_finite(stats))


def _finite(stats: dict) -> dict:
    """``stats`` with NaN as None (the formatters' 'undefined')."""

    def fix(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return {k: [fix(x) for x in v] if isinstance(v, list) else fix(v) for k, v in stats.items()}


def format_difference(stats: dict) -> str:
    """``+mean [lo, hi]`` of a paired difference (– when undefined)."""
    mean = stats.get("mean")
    if mean is None or not math.isfinite(mean):
        return "–"
    lo, hi = stats.get("ci95") or [float("nan")] * 2
    text = _signed(mean)
    if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
        text += f" [{_signed(lo)}, {_signed(hi)}]"
    return text


def _signed(x: float) -> str:
    s = format_number(abs(x))
    if s == format_number(0.0) or x == 0:
        return s
    return ("+" if x > 0 else "−") + s


# ----------------------------------------------------------------------------- tables
def _row(cells: Iterable[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _blocks(res: Results, forces: Sequence[float] | None) -> list[tuple[str, set[float]]]:
    under = {f for f in res.forces() if f > 0} if forces is None else {float(f) for f in forces}
    out = []
    if 0.0 in res.forces():
        out.append(("0 N", {0.0}))
    if under:
        out.append((_forces_text(under), under))
    return out


def _forces_text(forces: set[float]) -> str:
    """``15/30/40 N`` for a pooled set of forces."""
    return "/".join(f"{f:g}" for f in sorted(forces)) + " N"


def table1(res: Results, under_forces: Sequence[float] | None = None) -> str:
    """The paper's Table 1 layout: one row per controller, the four metrics without force and
    under force (pooled over tasks; under force pooled over ``under_forces``, default all > 0)."""
    blocks = _blocks(res, under_forces)
    head = ["controller"]
    for name, _ in blocks:
        head += [f"{title} · {name}" for _, title in TABLE1_METRICS]
    lines = [_row(head), _row(["---"] * len(head))]
    for label in res.labels():
        row = [label]
        for _, fset in blocks:
            cells = [c for c in res.cells if c.label == label and c.force_n in fset]
            row += [_fmt_metric(pooled(cells, k), k) if cells else "–" for k, _ in TABLE1_METRICS]
        lines.append(_row(row))
    return "\n".join(lines)


def paired_table(
    res: Results, baseline: str = "ik", under_forces: Sequence[float] | None = None
) -> str:
    """Paired differences (controller − ``baseline``) per block, with 95 % intervals."""
    base = [c for c in res.cells if c.label == baseline]
    blocks = _blocks(res, under_forces)
    head = ["controller", "block", "pairs"]
    head += [f"Δ {title}" + (" (points)" if k == "success" else "") for k, title in TABLE1_METRICS]
    lines = [_row(head), _row(["---"] * len(head))]
    for label in res.labels():
        if label == baseline:
            continue
        for name, fset in blocks:
            cells = [c for c in res.cells if c.label == label and c.force_n in fset]
            diffs = [paired(cells, base, k) for k, _ in TABLE1_METRICS]
            n = diffs[0].get("n", 0)
            lines.append(_row([label, name, str(n), *(format_difference(d) for d in diffs)]))
    return "\n".join(lines)


def task_table(res: Results, task: str, baseline: str = "ik") -> str:
    """One task: a row per (controller, force) with the four metrics and the paired differences
    of tracking and success against ``baseline`` in the same cell."""
    head = ["controller", "force N", "episodes", *(t for _, t in TABLE1_METRICS)]
    head += [f"Δ tracking cm vs {baseline}", f"Δ success points vs {baseline}"]
    lines = [_row(head), _row(["---"] * len(head))]
    for label in res.labels():
        for force in res.forces():
            cell = [c for c in res.cells if (c.label, c.task, c.force_n) == (label, task, force)]
            if not cell:
                continue
            base = [c for c in res.cells if (c.label, c.task, c.force_n) == (baseline, task, force)]
            row = [label, f"{force:g}", str(len(cell[0].episodes))]
            row += [_fmt_metric(pooled(cell, k), k) for k, _ in TABLE1_METRICS]
            if base and label != baseline:
                row += [format_difference(paired(cell, base, k)) for k in ("tracking_error_cm",)]
                row += [format_difference(paired(cell, base, "success"))]
            else:
                row += ["", ""]
            lines.append(_row(row))
    return "\n".join(lines)


def pairing_warnings(res: Results) -> list[str]:
    """Cells whose seeds differ from the other controllers' in the same (task, force)."""
    out = []
    by_key: dict[tuple[str, float], dict[str, tuple[int, ...]]] = {}
    for c in res.cells:
        by_key.setdefault((c.task, c.force_n), {})[c.label] = c.seeds
    for (task, force), seeds in sorted(by_key.items()):
        if len(set(seeds.values())) > 1:
            detail = "; ".join(f"{k}: {_seed_text(v)}" for k, v in sorted(seeds.items()))
            out.append(f"{task} at {force:g} N: the controllers ran different seeds ({detail})")
    return out


def _seed_text(seeds: tuple[int, ...]) -> str:
    if seeds and list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(map(str, seeds))


def provenance(res: Results) -> str:
    """What the numbers come from: files, episodes per cell, seeds, operator, machine, wall time."""
    eps = sorted({len(c.episodes) for c in res.cells})
    seeds = sorted({_seed_text(c.seeds) for c in res.cells})
    wall = sum(c.wall_s for c in res.cells)
    n_eps = sum(len(c.episodes) for c in res.cells)
    lines = [
        f"- from {', '.join(f'`{s["name"]}`' for s in res.sources)}: "
        f"{len(res.labels())} controllers × {len(res.tasks())} tasks × "
        f"{len(res.forces())} force levels ({', '.join(f'{f:g}' for f in res.forces())} N), "
        f"{'/'.join(map(str, eps))} episodes a cell, seeds {', '.join(seeds)}",
        f"- {n_eps} episodes, {wall:.0f} s of cell wall time in all "
        f"({wall / max(n_eps, 1):.2f} s an episode)",
    ]
    overrides = {json.dumps(s["operator_overrides"], sort_keys=True) for s in res.sources}
    if overrides != {"{}"}:
        lines.append(f"- operator overrides: {'; '.join(sorted(overrides))}")
    machines = sorted(
        {
            f"{m.get('platform')}, {m.get('cpu_usable')} CPUs, Python {m.get('python')}, "
            f"MuJoCo {m.get('mujoco')}"
            for m in (s["machine"] for s in res.sources)
        }
    )
    lines += [f"- machine: {m}" for m in machines]
    lines += [f"- **unpaired**: {w}" for w in pairing_warnings(res)]
    return "\n".join(lines)


def build_report(
    res: Results,
    baseline: str = "ik",
    under_forces: Sequence[float] | None = None,
    heading_level: int = 3,
) -> str:
    """The whole markdown report (ends with a newline): provenance, Table 1, paired differences
    against ``baseline`` (when it is present), one table per task."""
    h = "#" * heading_level
    blocks = " and ".join(
        "without force (0 N)"
        if name == "0 N"
        else f"under force ({name}{', pooled' if len(fset) > 1 else ''})"
        for name, fset in _blocks(res, under_forces)
    )
    parts = [
        provenance(res),
        "",
        f"{h} Table 1: all tasks pooled, {blocks}",
        "",
        table1(res, under_forces),
    ]
    if baseline in res.labels() and len(res.labels()) > 1:
        parts += [
            "",
            f"{h} Paired differences against `{baseline}` (same task, force and seed)",
            "",
            paired_table(res, baseline, under_forces),
        ]
    for task in res.tasks():
        parts += ["", f"{h} `{task}`", "", task_table(res, task, baseline)]
    parts += [
        "",
        "Means ± half-width of the 95 % interval (Student t), success % with its Wilson "
        "interval; Δ = controller − baseline over paired episodes, [95 % interval].",
    ]
    return "\n".join(parts) + "\n"


# ----------------------------------------------------------------------------- markers
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def markers(name: str) -> tuple[str, str]:
    """The begin and end marker lines of block ``name``."""
    if not _NAME.match(name):
        raise ReportError(f"block name {name!r} must be letters, digits, '_', '.' or '-'")
    return f"<!-- report:begin {name} -->", f"<!-- report:end {name} -->"


def insert_block(text: str, name: str, block: str) -> str:
    """``text`` with the lines between block ``name``'s markers replaced by ``block``; where the
    markers are absent, the block (with its markers) is appended at the end. Everything outside
    the markers is kept byte for byte. ReportError for a marker found twice or out of order."""
    begin, end = markers(name)
    nb, ne = text.count(begin), text.count(end)
    body = block if block.endswith("\n") else block + "\n"
    if nb == ne == 0:
        sep = "" if not text or text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        return f"{text}{sep}{begin}\n{body}{end}\n"
    if nb != 1 or ne != 1:
        raise ReportError(
            f"block {name!r}: expected one {begin} and one {end}, found {nb} and {ne}"
        )
    i = text.index(begin) + len(begin)
    j = text.index(end)
    if j < i:
        raise ReportError(f"block {name!r}: {end} comes before {begin}")
    return f"{text[:i]}\n{body}{text[j:]}"

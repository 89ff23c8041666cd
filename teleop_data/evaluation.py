"""Closed-loop evaluation: a controller × tasks × external-force grid, scored from true sim state.

Each (task, force) *cell* runs ``episodes`` episodes of the full teleoperation loop (scripted
operator → clutch → safety → controller → PD) with the fixed seeds ``seed, seed + 1, …``. The
seeds are the same for every controller and force level, so two runs of the same grid pair up
episode by episode (:func:`teleop_data.metrics.paired_difference` on ``per_episode``).

Results are plain JSON-ready dicts: NaN (a metric undefined for an episode, e.g. no hand ever
engaged) becomes ``None``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import math
import multiprocessing
import numbers
import os
import platform
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from typing import Any

import numpy as np
from tqdm import tqdm

from teleop_data.contract import TASKS
from teleop_data.forces import ForceConfig
from teleop_data.metrics import TraceRecorder, aggregate, episode_metrics
from teleop_data.operators import make_operator
from teleop_data.operators.overrides import operator_config
from teleop_data.robot import CONTROL_DT, menagerie_g1_xml
from teleop_data.sim import TeleopSim

# Aggregate metrics a cell reports, in table order (names as metrics.aggregate gives them).
CELL_METRICS: tuple[str, ...] = (
    "success_rate",
    "tracking_error_cm",
    "orientation_error_deg",
    "smoothness_rad_s2",
    "jerk",
    "torque_nm",
    "energy",
)

_SAFETY_LOGGER = "teleop_data.safety"
_CLASSICAL = ("ik", "ik_gravity", "ik_dob")
"""= controllers.CLASSICAL_CONTROLLERS, without importing MuJoCo and mink (tested equal)."""


def controller_spec_error(controller: object) -> str | None:
    """Why ``controller`` is not a valid controller spec, or None when it is."""
    if not isinstance(controller, str):
        return f"controller must be a string, got {controller!r}"
    if controller in _CLASSICAL:
        return None
    if controller.startswith("policy:"):
        from teleop_data.controllers import split_policy_spec

        try:
            split_policy_spec(controller)
        except ValueError as e:
            return str(e)
        return None
    from teleop_data.controllers import CONTROLLERS  # lazy: it loads MuJoCo and mink

    return f"unknown controller {controller!r}; valid: {', '.join(CONTROLLERS)}"


LABEL_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-+")
"""Characters of a controller label (``LABEL=SPEC``): it names a file and a table row."""


def split_label(entry: str) -> tuple[str, str]:
    """``LABEL=SPEC`` → (LABEL, SPEC); a plain ``SPEC`` is its own label (``ik`` → (ik, ik)).

    ``=`` counts as a label separator only when what precedes it is a valid label (letters,
    digits, ``_ . - +``), so a ``policy:`` path holding ``=`` still works as a plain spec.
    """
    head, sep, tail = entry.partition("=")
    if sep and head and set(head) <= LABEL_CHARS and not head.startswith("policy"):
        return head, tail
    return entry, entry


def label_slug(label: str) -> str:
    """A file-name-safe form of a controller label (``policy:a/b@int8`` → ``policy-a-b-int8``)."""
    out = "".join(c if c in LABEL_CHARS else "-" for c in label).strip("-.")
    return out or "controller"


@dataclass
class EvalConfig:
    """One evaluation grid: ``controllers`` × ``tasks`` × ``forces_n`` (N at each palm).

    Each controller is a spec (``ik``, ``ik_gravity``, ``ik_dob``, ``policy:PATH[@int8]``) or
    ``LABEL=SPEC`` (the label names its rows and files). ``episodes`` per cell with seeds
    ``seed … seed + episodes − 1``, the same for every controller and force (paired episodes);
    ``jobs`` worker processes run cells in parallel (1: in this process). ``operator`` overrides
    fields of the scripted operator (:mod:`teleop_data.operators.overrides`).
    """

    controllers: tuple[str, ...] = ("ik",)
    tasks: tuple[str, ...] = TASKS
    forces_n: tuple[float, ...] = (0.0,)
    episodes: int = 50
    seed: int = 0
    jobs: int = 1
    operator: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ctrls = (self.controllers,) if isinstance(self.controllers, str) else self.controllers
        ctrls = tuple(ctrls)
        if not ctrls:
            raise ValueError("EvalConfig.controllers must name at least one controller")
        labels: dict[str, str] = {}
        for entry in ctrls:
            if not isinstance(entry, str):
                raise ValueError(f"EvalConfig.controllers: {entry!r} is not a string")
            label, spec = split_label(entry)
            if (err := controller_spec_error(spec)) is not None:
                raise ValueError(f"EvalConfig.controllers: {err}")
            if label in _CLASSICAL and label != spec:
                raise ValueError(
                    f"EvalConfig.controllers: {entry!r} would label {spec} as the controller "
                    f"{label}; choose another label"
                )
            slug = label_slug(label)
            if slug in labels:
                raise ValueError(
                    f"EvalConfig.controllers: {entry!r} and {labels[slug]!r} share the label "
                    f"{slug!r}; name them apart with LABEL=SPEC"
                )
            labels[slug] = entry
        self.controllers = ctrls
        tasks = (self.tasks,) if isinstance(self.tasks, str) else tuple(self.tasks)
        if not tasks:
            raise ValueError(f"EvalConfig.tasks must name at least one task; valid: {_tasks()}")
        for t in tasks:
            if t not in TASKS:
                raise ValueError(f"EvalConfig.tasks: unknown task {t!r}; valid: {_tasks()}")
        self.tasks = tasks
        forces = (self.forces_n,) if isinstance(self.forces_n, numbers.Real) else self.forces_n
        forces = tuple(forces)
        if not forces:
            raise ValueError("EvalConfig.forces_n must hold at least one force magnitude (N)")
        for f in forces:
            if isinstance(f, bool) or not isinstance(f, numbers.Real) or not math.isfinite(f):
                raise ValueError(f"EvalConfig.forces_n: {f!r} is not a finite force in N")
            if f < 0:
                raise ValueError(f"EvalConfig.forces_n: {f!r} must be ≥ 0 N")
        self.forces_n = tuple(float(f) for f in forces)
        for name, lo in (("episodes", 1), ("jobs", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(f"EvalConfig.{name} must be an integer ≥ {lo}, got {v!r}")
            setattr(self, name, int(v))

        try:
            operator_config(self.operator)
        except ValueError as e:
            raise ValueError(f"EvalConfig.operator: {e}") from None
        self.operator = {
            k: list(v) if isinstance(v, tuple | list) else v for k, v in self.operator.items()
        }

    @property
    def n_episodes_total(self) -> int:
        """Episodes over the whole grid."""
        return len(self.controllers) * len(self.tasks) * len(self.forces_n) * self.episodes

    def cells(self) -> list[tuple[str, str, float]]:
        """The grid's cells as (controller entry, task, force N), controller-major."""
        return [(c, t, f) for c in self.controllers for t in self.tasks for f in self.forces_n]


def _tasks() -> str:
    return ", ".join(TASKS)


def nan_to_none(obj: Any) -> Any:
    """``obj`` with every NaN float replaced by None, recursively (dicts, lists, tuples).

    Numpy scalars and arrays become plain Python values / lists, so the result is
    ``json.dump``-able with ``allow_nan=False`` (±inf is left as it is).
    """
    if isinstance(obj, dict):
        return {k: nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [nan_to_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return nan_to_none(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj


@contextlib.contextmanager
def quiet_safety_log(verbose: bool = False) -> Iterator[None]:
    """Raise the safety layer's logger to ERROR for the block, unless ``verbose``.

    The safety layer warns on every held tick (e.g. before the first controller frame), which in
    an evaluation of thousands of episodes is noise.
    """
    if verbose:
        yield
        return
    log = logging.getLogger(_SAFETY_LOGGER)
    old = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(old)


def run_cell(
    controller: str,
    task: str,
    force_n: float,
    episodes: int,
    seed: int,
    progress: Callable[[int], object] | None = None,
    *,
    verbose: bool = False,
    operator: dict[str, Any] | None = None,
) -> dict:
    """Run one evaluation cell: ``episodes`` episodes of ``task`` under palm forces of
    ``force_n`` N, with seeds ``seed + i``. ``controller`` is a spec or ``LABEL=SPEC``;
    ``operator`` overrides fields of the scripted operator (validated; see
    :func:`teleop_data.operators.overrides.operator_config`).

    ``progress(1)`` is called after every finished episode (e.g. ``tqdm.update``). Returns a
    JSON-ready dict (NaN → None) with ``controller`` (the spec), ``label``, ``task``,
    ``force_n``, ``force_cap_n`` (the largest force a hold can apply, |F_max| in N: a larger
    ``force_n`` is clipped per axis to F_max in every draw), ``episodes``,
    ``seeds``, the aggregates of :data:`CELL_METRICS` (see :func:`teleop_data.metrics.aggregate`
    for their fields and units), ``per_episode`` (each episode's metrics and seed) and ``wall_s``.

    Raises RobotModelError when the G1 model cannot be loaded, ValueError for a bad task or
    controller, NotImplementedError for a policy controller this build cannot load.
    """
    if episodes < 1:
        raise ValueError(f"run_cell: episodes must be ≥ 1, got {episodes}")
    t0 = time.perf_counter()
    label, spec = split_label(controller)
    seeds = [int(seed) + i for i in range(episodes)]
    metrics: list[dict[str, float]] = []
    with quiet_safety_log(verbose):
        loop = _cell_loop(spec, task, force_n, operator)
        for s in seeds:
            metrics.append(_episode_metrics(loop, s))
            if progress is not None:
                progress(1)
    agg = aggregate(metrics)
    # The largest palm force a hold can apply: each draw is clipped per axis to F_max, so a
    # force beyond |F_max| (the box corner) is never applied as asked.
    cap = round(float(np.linalg.norm(loop.sim.f_max, axis=1).max()), 3)
    cell = {
        "controller": spec,
        "label": label,
        "task": task,
        "force_n": float(force_n),
        "force_cap_n": cap,
        "episodes": episodes,
        "seeds": seeds,
        **{k: agg[k] for k in CELL_METRICS},
        "per_episode": [{"seed": s, **m} for s, m in zip(seeds, metrics, strict=True)],
        "wall_s": time.perf_counter() - t0,
    }
    return nan_to_none(cell)


def _cell_loop(spec: str, task: str, force_n: float, operator: dict[str, Any] | None):
    """The teleoperation loop of one cell: ``task`` under palm forces of ``force_n`` N, the
    controller ``spec`` and the scripted operator (with ``operator`` overrides)."""
    # Heavy imports here, so that importing this module (e.g. for the CLI's argument checks)
    # does not load MuJoCo and mink.
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop

    sim = TeleopSim(task, force=ForceConfig(magnitude_n=float(force_n)))
    ctrl = make_controller(spec)
    return TeleopLoop(sim, ctrl, make_operator(task, operator_config(operator)))


def _episode_metrics(loop, seed: int) -> dict[str, float]:
    """Run one episode of ``loop`` with ``seed``; its metrics (:func:`episode_metrics`) from
    the true sim state of every tick."""
    from teleop_data.loop import TickRecord

    capacity = int(math.ceil(loop.sim.task.max_duration_s / CONTROL_DT)) + 1
    rec = TraceRecorder(CONTROL_DT, capacity=capacity)

    def on_tick(r: TickRecord) -> None:
        rec.append(
            r.q, r.qd, r.tau, r.target_pos, r.target_quat, r.hand_pos, r.hand_quat, r.engaged
        )

    status = loop.run_episode(seed, on_tick=on_tick)
    return episode_metrics(rec.finish(status.success))


def machine_info() -> dict:
    """Where an evaluation ran: platform, CPUs, Python and library versions."""

    def version(dist: str) -> str | None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        usable = os.cpu_count()
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "cpu_usable": usable,
        "python": sys.version.split()[0],
        "mujoco": version("mujoco"),
        "mink": version("mink"),
        "numpy": version("numpy"),
    }


def _worker_init(verbose: bool) -> None:
    # A Ctrl-C reaches the whole process group: the parent stops the workers (terminate), so
    # they print no KeyboardInterrupt of their own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not verbose:
        logging.getLogger(_SAFETY_LOGGER).setLevel(logging.ERROR)


def evaluate(
    config: EvalConfig,
    progress: bool = True,
    *,
    verbose: bool = False,
    on_controller: Callable[[str, dict], object] | None = None,
) -> dict:
    """Run every (controller, task, force) cell of ``config``; returns a JSON-ready dict.

    Output: ``{"config": asdict(config), "operator": the operator's full settings, "machine":
    machine_info(), "created": ISO-8601 UTC time, "wall_s": seconds, "cells": [run_cell(...) for
    controller in controllers for task in tasks for force in forces_n]}`` (cells in that order
    whatever order they finish in). Every controller runs the same seeds in every cell, so the
    cells pair up episode by episode. ``progress`` shows a tqdm bar over all episodes on stderr;
    with ``jobs > 1`` it advances per finished cell. ``on_controller(slug, result)`` is called as
    soon as every cell of a controller is done, with that controller's part of the result (as
    :func:`split_by_controller` gives it), so a long run can save each controller on the way.
    """
    _check_before_running(config)
    run = _GridRun(config, on_controller)
    bar = _progress_bar(config, progress)
    try:
        if config.jobs == 1 or len(run.grid) == 1:
            _run_serial(config, run.grid, run.store, bar, verbose)
        else:
            _run_parallel(config, run.grid, run.store, bar, verbose)
    finally:
        bar.close()
    return run.result(run.cells)


def _check_before_running(config: EvalConfig) -> None:
    """Fail before any bar or worker: a missing robot model or an unloadable policy would
    otherwise surface only from inside the first cell (or from every worker at once)."""
    from teleop_data.controllers import make_controller

    menagerie_g1_xml()
    for entry in config.controllers:
        _, spec = split_label(entry)
        if spec.startswith("policy:"):
            make_controller(spec)


@dataclass
class _GridRun:
    """The cells of one :func:`evaluate` run as they finish (``cells[i]`` of ``grid[i]``, None
    until done), and the result built from them."""

    config: EvalConfig
    on_controller: Callable[[str, dict], object] | None
    created: str = field(init=False)  # ISO-8601 UTC
    t_start: float = field(init=False)  # time.perf_counter(), s
    grid: list[tuple[str, str, float]] = field(init=False)
    cells: list[dict | None] = field(init=False)

    def __post_init__(self) -> None:
        self.created = datetime.now(UTC).isoformat(timespec="seconds")
        self.t_start = time.perf_counter()
        self.grid = self.config.cells()
        self.cells = [None] * len(self.grid)

    def result(self, done: list[dict]) -> dict:
        """The run's result with the cells ``done`` (see :func:`evaluate`)."""
        return {
            "config": nan_to_none(asdict(self.config)),
            "operator": nan_to_none(asdict(operator_config(self.config.operator))),
            "machine": machine_info(),
            "created": self.created,
            "wall_s": time.perf_counter() - self.t_start,
            "cells": done,
        }

    def store(self, i: int, cell: dict) -> None:
        """Keep cell ``i``; once its controller's cells are all done, hand them on."""
        self.cells[i] = cell
        entry = self.grid[i][0]
        mine = [self.cells[k] for k, g in enumerate(self.grid) if g[0] == entry]
        if self.on_controller is not None and all(x is not None for x in mine):
            slug = label_slug(split_label(entry)[0])
            self.on_controller(slug, split_by_controller(self.result(mine))[slug])


def _progress_bar(config: EvalConfig, progress: bool):
    """A tqdm bar over the grid's episodes on stderr (disabled unless ``progress``)."""
    names = ", ".join(split_label(c)[0] for c in config.controllers)
    return tqdm(
        total=config.n_episodes_total,
        desc=f"evaluate {names}",
        unit="ep",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
    )


def _run_serial(
    c: EvalConfig,
    grid: list[tuple[str, str, float]],
    store: Callable[[int, dict], None],
    bar,
    verbose: bool,
) -> None:
    """Run the cells of ``grid`` one after another in this process; ``store(i, cell)`` takes
    each; the bar advances per episode."""
    for i, (ctrl, task, force) in enumerate(grid):
        bar.set_postfix_str(f"{split_label(ctrl)[0]} {task} {force:g} N")
        cell = run_cell(
            ctrl, task, force, c.episodes, c.seed, bar.update, verbose=verbose, operator=c.operator
        )
        store(i, cell)


def _run_parallel(
    c: EvalConfig,
    grid: list[tuple[str, str, float]],
    store: Callable[[int, dict], None],
    bar,
    verbose: bool,
) -> None:
    """Run the cells of ``grid`` in ``c.jobs`` spawned worker processes; ``store(i, cell)``
    takes each as it finishes."""
    # spawn, not fork: the parent may hold threads (tqdm's monitor) and MuJoCo state.
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(
        max_workers=min(c.jobs, len(grid)),
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(verbose,),
    ) as pool:
        futures = {
            pool.submit(
                run_cell,
                ctrl,
                task,
                force,
                c.episodes,
                c.seed,
                verbose=verbose,
                operator=c.operator,
            ): i
            for i, (ctrl, task, force) in enumerate(grid)
        }
        try:
            for fut in cf.as_completed(futures):
                i = futures[fut]
                store(i, fut.result())
                bar.update(c.episodes)
                ctrl, task, force = grid[i]
                bar.set_postfix_str(f"done {split_label(ctrl)[0]} {task} {force:g} N")
        except BaseException:
            for proc in list((pool._processes or {}).values()):  # running cells end now
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def split_by_controller(result: dict) -> dict[str, dict]:
    """An :func:`evaluate` result as one result per controller, keyed by the label's file slug
    (``{slug: result with only that controller's cells and config.controllers = [entry]}``), in
    the config's controller order: what ``evaluate --out DIR`` writes, one JSON file each."""
    out: dict[str, dict] = {}
    for entry in result["config"]["controllers"]:
        label, _ = split_label(entry)
        part = {k: v for k, v in result.items() if k != "cells"}
        part["config"] = {**result["config"], "controllers": [entry]}
        part["cells"] = [c for c in result["cells"] if c.get("label", c["controller"]) == label]
        # wall_s: this controller's cells; run_wall_s: the whole run they were part of.
        part["wall_s"] = sum(float(c.get("wall_s") or 0.0) for c in part["cells"])
        part["run_wall_s"] = result.get("wall_s")
        out[label_slug(label)] = part
    return out


# --------------------------------------------------------------------------------------------
# Markdown table
# --------------------------------------------------------------------------------------------

_DASH = "–"


def format_number(x: float | None) -> str:
    """A number with about three significant digits, without exponents for table sizes."""
    if x is None or not math.isfinite(x):
        return _DASH
    a = abs(x)
    if a >= 100:
        return f"{x:.0f}"
    if a >= 10:
        return f"{x:.1f}"
    return f"{x:.2f}"


def format_mean_ci(stats: dict) -> str:
    """``mean ± half-width`` of a 95 % interval (just the mean when the interval is undefined)."""
    mean = stats.get("mean")
    lo, hi = (stats.get("ci95") or [None, None])[:2]
    if mean is None:
        return _DASH
    if lo is None or hi is None:
        return _num(mean)
    return f"{_num(mean)} ± {_num((hi - lo) / 2)}"


def format_success(stats: dict) -> str:
    """Success rate as ``percent (lo–hi)`` of its 95 % interval (– when undefined)."""
    mean = stats.get("mean")
    if mean is None:
        return _DASH
    lo, hi = stats.get("ci95") or [None, None]
    text = f"{100 * mean:.0f}"
    if lo is not None and hi is not None:
        text += f" ({100 * lo:.0f}–{100 * hi:.0f})"
    return text


_num = format_number
_mean_pm = format_mean_ci
_success = format_success

_HEADER = (
    "controller",
    "task",
    "force N",
    "episodes",
    "success % (95 % CI)",
    "tracking cm mean / p95",
    "orientation deg",
    "smoothness rad/s²",
    "jerk rad/s³",
    "torque N·m",
    "energy J",
)


def format_force(cell: dict) -> str:
    """A cell's force as asked, with what was applied where the clip to F_max cut every draw
    (``1e+09 (≤ 107 applied)``)."""
    asked, cap = cell["force_n"], cell.get("force_cap_n")
    if cap is None or asked <= cap:
        return f"{asked:g}"
    return f"{asked:g} (≤ {cap:.0f} applied)"


def clipped_forces(cells: list[dict]) -> str | None:
    """One line about the forces that were beyond F_max (None when none was)."""
    cut = {
        c["force_n"]: c["force_cap_n"]
        for c in cells
        if c.get("force_cap_n") is not None and c["force_n"] > c["force_cap_n"]
    }
    if not cut:
        return None
    items = ", ".join(f"{a:g} N (at most {b:.0f} N applied)" for a, b in sorted(cut.items()))
    return (
        f"--force {items}: beyond a palm's capacity, each draw is clipped per axis to F_max "
        "(as documented); the table shows what was applied"
    )


def format_table(result: dict) -> str:
    """Markdown table of an :func:`evaluate` result (or a list of cells), one row per cell.

    Metrics read ``mean ± half-width of the 95 % interval``; success is a percentage with its
    Wilson interval; ``–`` marks an undefined value.
    """
    cells = result["cells"] if isinstance(result, dict) else result
    rows = [_HEADER, tuple("---" for _ in _HEADER)]
    for c in cells:
        tr = c["tracking_error_cm"]
        rows.append(
            (
                c.get("label", c["controller"]),
                c["task"],
                format_force(c),
                str(c["episodes"]),
                _success(c["success_rate"]),
                f"{_num(tr.get('mean'))} / {_num(tr.get('p95'))}",
                _mean_pm(c["orientation_error_deg"]),
                _mean_pm(c["smoothness_rad_s2"]),
                _mean_pm(c["jerk"]),
                _mean_pm(c["torque_nm"]),
                _mean_pm(c["energy"]),
            )
        )
    return "\n".join("| " + " | ".join(r) + " |" for r in rows)

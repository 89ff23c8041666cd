"""``evaluate``: score controllers in closed loop over tasks × external-force levels.

Runs the full teleoperation loop with the scripted operator (see :mod:`teleop_data.evaluation`),
prints a markdown table and writes the results as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from teleop_data.cli.argtypes import fail, nonneg_float, nonneg_int, positive_int
from teleop_data.contract import TASKS

PROG = "evaluate"

DESCRIPTION = """\
Evaluate teleoperation controllers for the Unitree G1 arms in MuJoCo.

For every controller, task and external palm-force level (one cell each), run episodes of the
full loop (scripted human operator, clutch, safety layer, controller, motor PD) and report the
success rate, hand tracking and orientation error, joint smoothness and jerk, torque and energy,
each with a 95 % interval. Every controller runs the same episode seeds in every cell, so the
results pair up episode by episode. Prints a markdown table; --out writes everything as JSON
(per-episode metrics included, NaN as null); `report` turns saved JSON into the comparison tables
and figures.
"""

EPILOG = """\
examples:
  evaluate --controller ik --task pick_place --episodes 50 --out results/ik.json
  evaluate --controller ik ik_gravity ik_dob --task all --force 0 10 20 30 40 --seed 1000 \\
      --jobs 2 --out results/compare/           # one JSON per controller in the folder
  evaluate --controller ik BC=policy:outputs/bc/pretrained_model@int8 --task door --episodes 20
  evaluate --controller ik_dob --operator speed_mps=0.3,0.4 reaction_delay_s=0.3 --task door

Controllers: ik, ik_gravity, ik_dob, policy:PATH[@int8], each optionally LABEL=SPEC (the label
names the rows and the output file). Every controller and force level runs the same episode
seeds (SEED, SEED+1, ...), so results of two runs with the same --seed and --episodes pair up
episode by episode too.
--operator KEY=VALUE sets fields of the scripted operator (recorded in the JSON): speed_mps,
reaction_delay_s, latency_s, tremor_hz, tremor_amp_m, overshoot_m take LO,HI (uniform per
episode) or one number; rates_hz one or more rates; timestamp_jitter_s, tremor_amp_rad,
overshoot_prob, regrip_prob, correction_gain, correction_limit_m one number.
The robot model comes from mujoco_menagerie; offline, set MENAGERIE_ROOT to a folder holding
unitree_g1/ (in this repository's CI: MENAGERIE_ROOT=../shared/menagerie).
Exit status: 0 ok, 1 the evaluation could not run (robot model, policy), 2 bad arguments.
"""


def build_parser() -> argparse.ArgumentParser:
    """The ``evaluate`` argument parser."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--controller",
        nargs="+",
        default=["ik"],
        metavar="SPEC",
        help="one or more of ik | ik_gravity | ik_dob | policy:PATH (a LeRobot pretrained_model "
        "folder; append @int8 for teleop_lstm's quantised CPU fast path), each optionally "
        "LABEL=SPEC; default: ik",
    )
    p.add_argument(
        "--task",
        nargs="+",
        default=["all"],
        metavar="TASK",
        help=f"one or more of {', '.join(TASKS)}, or all (default: all)",
    )
    p.add_argument(
        "--force",
        nargs="+",
        type=nonneg_float("force in N"),
        default=[0.0],
        metavar="N",
        help="external force magnitude(s) at each palm, in newtons, one cell each "
        "(e.g. --force 0 15 30 40; default: 0)",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=50,
        metavar="K",
        help="episodes per (task, force) cell (default: 50)",
    )
    p.add_argument(
        "--seed",
        type=nonneg_int,
        default=0,
        help="first episode seed; episode i uses SEED+i (default: 0)",
    )
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=1,
        metavar="N",
        help="worker processes, one cell each at a time (default: 1)",
    )
    p.add_argument(
        "--operator",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="override fields of the scripted operator (see below); recorded in the JSON",
    )
    p.add_argument(
        "--out",
        type=Path,
        metavar="PATH",
        help="write the results as JSON: PATH ending in .json gets everything in one file, any "
        "other PATH is a folder that gets one <label>.json per controller",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="with --out FOLDER: keep the controllers whose <label>.json is already there from "
        "the same tasks, forces, episodes, seed and operator, and run only the others",
    )
    p.add_argument("--markdown", type=Path, metavar="FILE", help="also write the table here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--verbose", action="store_true", help="show the safety layer's warnings (held ticks)"
    )
    return p


def _check_outputs(args: argparse.Namespace, folder: bool) -> None:
    """Every output path proved writable before any episode runs (FileProblem otherwise)."""
    from teleop_data.fileio import check_output_dir, check_output_file

    if args.out is not None:
        (check_output_dir if folder else check_output_file)(args.out, "--out")
    if args.markdown is not None:
        check_output_file(args.markdown, "--markdown")


_SAME_RUN = ("tasks", "forces_n", "episodes", "seed", "operator")
"""Config fields that must match for --resume to keep a controller's saved results."""


def _resume(config, folder: Path):
    """(config with only the controllers still to run, or None; the kept results). ValueError
    when a saved file was made with other settings."""
    from dataclasses import asdict, replace

    from teleop_data.evaluation import label_slug, split_label
    from teleop_data.fileio import read_result

    want = json.loads(json.dumps(asdict(config)))
    todo, kept = [], []
    for entry in config.controllers:
        path = folder / f"{label_slug(split_label(entry)[0])}.json"
        if not path.is_file():
            todo.append(entry)
            continue
        saved = read_result(path, "move it away or drop --resume")
        got = saved["config"]
        diff = [k for k in _SAME_RUN if got.get(k) != want[k]]
        if got.get("controllers") != [entry]:
            diff.insert(0, "controllers")
        if diff:
            raise ValueError(
                f"--resume: {path} was made with other {', '.join(diff)} "
                f"({', '.join(f'{k}={got.get(k)!r}' for k in diff)}); move it away or drop --resume"
            )
        print(f"kept {path}", file=sys.stderr)
        kept.append(saved)
    if not todo:
        return None, kept
    return replace(config, controllers=tuple(todo)), kept


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Argument errors exit through argparse (status 2); SIGINT and SIGTERM end the run in one
    line that says what was kept (status 130, 143).
    """
    from teleop_data.cli.signals import EXIT_CODES, signal_name, stop_on_signals

    args = build_parser().parse_args(argv)
    with stop_on_signals():
        try:
            return _run(args)
        except KeyboardInterrupt as e:  # before or after the episodes (_evaluate says its own)
            return fail(PROG, f"stopped by {signal_name(e)}", EXIT_CODES[signal_name(e)])


def _config(args: argparse.Namespace):
    """The EvalConfig the arguments ask for; ValueError with a one-line message if they are bad."""
    from teleop_data.evaluation import EvalConfig, controller_spec_error, split_label
    from teleop_data.operators.overrides import parse_overrides

    tasks: list[str] = []
    for t in args.task:
        if t == "all":
            tasks.extend(TASKS)
        elif t in TASKS:
            tasks.append(t)
        else:
            raise ValueError(f"unknown task {t!r}; valid: {', '.join((*TASKS, 'all'))}")
    for entry in args.controller:
        if (err := controller_spec_error(split_label(entry)[1])) is not None:
            raise ValueError(err)
    return EvalConfig(
        controllers=tuple(dict.fromkeys(args.controller)),
        operator=parse_overrides(args.operator),
        tasks=tuple(dict.fromkeys(tasks)),
        forces_n=tuple(dict.fromkeys(args.force)),
        episodes=args.episodes,
        seed=args.seed,
        jobs=args.jobs,
    )


def _run(args: argparse.Namespace) -> int:
    folder = args.out is not None and args.out.suffix != ".json"
    try:
        config = _config(args)
        if args.resume and not folder:
            raise ValueError("--resume needs --out FOLDER (one JSON per controller)")
        _check_outputs(args, folder)
        kept: list[dict] = []
        if args.resume:
            config, kept = _resume(config, args.out)
    except ValueError as e:  # FileProblem too: a bad output path or a damaged saved result
        return fail(PROG, str(e), 2)
    if config is None:
        print(f"every controller is already in {args.out}: nothing to run", file=sys.stderr)
        return 0
    writes = _Writes()
    try:
        result, wall = _evaluate(config, args, folder, writes)
    except SystemExit as e:  # _evaluate's way out with a one-line error
        return int(e.code)
    from teleop_data.evaluation import clipped_forces, format_table

    cells = [c for r in kept for c in r["cells"]] + result["cells"]
    table = format_table(cells)
    print(table)
    if (note := clipped_forces(cells)) is not None:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    if args.out is not None and not folder:
        writes.json(args.out, result)
    if args.markdown is not None:
        writes.text(args.markdown, table + "\n")
    n = config.n_episodes_total
    print(
        f"{n} episodes in {len(result['cells'])} cells, {wall:.1f} s wall "
        f"({wall / n:.2f} s an episode)",
        file=sys.stderr,
    )
    return 1 if writes.failed else 0


class _Writes:
    """The outputs, each written atomically; one that fails goes to a fallback file, named in
    one line (``failed`` counts them: the exit status is then 1), and the run goes on."""

    def __init__(self) -> None:
        self.failed = 0
        self.written: list[Path] = []

    def text(self, path: Path, text: str) -> None:
        from teleop_data.fileio import SavedElsewhere, save_text

        try:
            save_text(path, text)
        except OSError as e:  # SavedElsewhere names the fallback file
            self.failed += 1
            if not isinstance(e, SavedElsewhere):
                e = OSError(f"cannot write {path} ({e.strerror or e}), nor a fallback file")
            fail(PROG, str(e), 1)
            return
        self.written.append(path)
        print(f"wrote {path}", file=sys.stderr)

    def json(self, path: Path, result: dict) -> None:
        from teleop_data.evaluation import nan_to_none

        self.text(path, json.dumps(nan_to_none(result), indent=2, allow_nan=False) + "\n")


def _evaluate(
    config, args: argparse.Namespace, folder: bool, writes: _Writes
) -> tuple[dict, float]:
    """Run the evaluation (each controller saved into the --out folder as soon as it is done);
    (result, wall s). Exits through SystemExit(code) after a one-line error."""
    # The heavy imports (MuJoCo, mink) only once the arguments are known to be good.
    from teleop_data.evaluation import evaluate
    from teleop_data.robot import RobotModelError

    def save(slug: str, part: dict) -> None:
        writes.json(args.out / f"{slug}.json", part)

    kwargs = {"progress": not args.no_progress, "on_controller": save if folder else None}
    t0 = time.perf_counter()
    try:
        if args.verbose:
            import logging

            from tqdm.contrib.logging import logging_redirect_tqdm

            logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
            with logging_redirect_tqdm():
                result = evaluate(config, verbose=True, **kwargs)
        else:
            result = evaluate(config, **kwargs)
    except (RobotModelError, NotImplementedError, OSError) as e:  # OSError: policy:PATH
        raise SystemExit(fail(PROG, str(e), 1)) from None
    except KeyboardInterrupt as e:
        from teleop_data.cli.signals import EXIT_CODES, signal_name

        kept = ", ".join(str(p) for p in writes.written)
        again = "; the same command with --resume runs only the others"
        what = f"kept {kept}{again}" if kept else "nothing was written"
        name = signal_name(e)
        raise SystemExit(fail(PROG, f"stopped by {name}; {what}", EXIT_CODES[name])) from None
    return result, time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())

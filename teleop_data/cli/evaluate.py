"""``evaluate``: score a controller in closed loop over tasks × external-force levels.

Runs the full teleoperation loop with the scripted operator (see :mod:`teleop_data.evaluation`),
prints a markdown table and writes the results as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from teleop_data.cli.argtypes import nonneg_float, nonneg_int, positive_int
from teleop_data.contract import TASKS

PROG = "evaluate"

DESCRIPTION = """\
Evaluate a teleoperation controller for the Unitree G1 arms in MuJoCo.

For every task and external palm-force level (one cell each), run episodes of the full loop
(scripted human operator, clutch, safety layer, controller, motor PD) and report the success
rate, hand tracking and orientation error, joint smoothness and jerk, torque and energy, each
with a 95 % interval. Prints a markdown table; --out writes everything as JSON (per-episode
metrics included, NaN as null).
"""

EPILOG = """\
examples:
  evaluate --controller ik --task pick_place --episodes 50 --out results/ik.json
  evaluate --controller ik_gravity --task all --force 0 15 30 40 --jobs 2 \\
      --out results/ik_gravity.json --markdown results/ik_gravity.md
  evaluate --controller policy:outputs/train/pretrained_model --task door --episodes 20

Every controller and force level runs the same episode seeds (SEED, SEED+1, ...), so results
of two runs with the same --seed and --episodes pair up episode by episode.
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
        default="ik",
        metavar="SPEC",
        help="ik | ik_gravity | policy:PATH (a LeRobot pretrained_model folder; append @int8 "
        "for teleop_lstm's quantised CPU fast path); default: ik",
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
    p.add_argument("--out", type=Path, metavar="FILE", help="write the results as JSON here")
    p.add_argument("--markdown", type=Path, metavar="FILE", help="also write the table here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--verbose", action="store_true", help="show the safety layer's warnings (held ticks)"
    )
    return p


def _fail(message: str, code: int) -> int:
    print(f"{PROG}: error: {' '.join(message.split())}", file=sys.stderr)
    return code


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` (parent folders created) through a temporary file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Argument errors exit through argparse (status 2).
    """
    return _run(build_parser().parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    from teleop_data.evaluation import EvalConfig, controller_spec_error

    tasks: list[str] = []
    for t in args.task:
        if t == "all":
            tasks.extend(TASKS)
        elif t in TASKS:
            tasks.append(t)
        else:
            return _fail(f"unknown task {t!r}; valid: {', '.join((*TASKS, 'all'))}", 2)
    if (err := controller_spec_error(args.controller)) is not None:
        return _fail(err, 2)
    try:
        config = EvalConfig(
            controller=args.controller,
            tasks=tuple(dict.fromkeys(tasks)),
            forces_n=tuple(dict.fromkeys(args.force)),
            episodes=args.episodes,
            seed=args.seed,
            jobs=args.jobs,
        )
    except ValueError as e:
        return _fail(str(e), 2)

    # The heavy imports (MuJoCo, mink) only once the arguments are known to be good.
    from teleop_data.evaluation import evaluate, format_table, nan_to_none
    from teleop_data.robot import RobotModelError

    t0 = time.perf_counter()
    try:
        if args.verbose:
            import logging

            from tqdm.contrib.logging import logging_redirect_tqdm

            logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
            with logging_redirect_tqdm():
                result = evaluate(config, progress=not args.no_progress, verbose=True)
        else:
            result = evaluate(config, progress=not args.no_progress)
    except (RobotModelError, NotImplementedError, OSError) as e:  # OSError: policy:PATH
        return _fail(str(e), 1)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    wall = time.perf_counter() - t0

    table = format_table(result)
    print(table)
    if args.out is not None:
        _write(args.out, json.dumps(nan_to_none(result), indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.out}", file=sys.stderr)
    if args.markdown is not None:
        _write(args.markdown, table + "\n")
        print(f"wrote {args.markdown}", file=sys.stderr)
    print(
        f"{config.n_episodes_total} episodes in {len(result['cells'])} cells, {wall:.1f} s wall",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

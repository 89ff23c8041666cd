"""``report``: the comparison tables, figures and recordings from saved ``evaluate`` results.

Subcommands: ``tables`` (markdown: Table 1 layout, paired differences, per-task tables; into a
file or between markers of an existing markdown file), ``figures`` (success and tracking error
against force, PNG), ``episode`` (one paired episode re-run under several controllers: a
tracking-error PNG and a side-by-side Rerun recording), ``curve`` (a PPO learning curve from its
JSON-lines log).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from teleop_data.cli.argtypes import fail, nonneg_float, nonneg_int

PROG = "report"

EPILOG = """\
examples:
  evaluate --controller ik ik_gravity ik_dob --task all --force 0 30 --episodes 10 \\
      --seed 1000 --out docs/results/compare
  report tables docs/results/compare --out docs/results/compare.md
  report tables docs/results/compare --insert docs/results.md --name comparison
  report figures docs/results/compare --outdir docs --prefix compare
  report episode --task pick_place --seed 1000 --force 30 --controller ik ik_dob \\
      --png docs/compare_episode.png --save paired.rrd
  report curve outputs/ppo/log.jsonl --out docs/ppo_curve.png --x step --y success tracking_cm

`tables` gives the same bytes for the same JSON. With --insert, the block goes between
<!-- report:begin NAME --> and <!-- report:end NAME --> (appended with its markers when they are
absent); everything else in the file is kept as it was.
Exit status: 0 ok, 1 the inputs cannot make a report, 2 bad arguments.
"""


def build_parser() -> argparse.ArgumentParser:
    """The ``report`` argument parser (one sub-parser per subcommand)."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description=__doc__.split("\n\n")[0].removeprefix("``report``: "),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    t = sub.add_parser("tables", help="markdown tables from evaluate JSON")
    _inputs(t)
    t.add_argument("--out", type=Path, metavar="FILE.md", help="write the markdown here")
    t.add_argument("--insert", type=Path, metavar="FILE.md", help="put it between the markers")
    t.add_argument("--name", default="comparison", help="the block's marker name (--insert)")
    t.add_argument("--baseline", default="ik", help="paired differences against this label")
    t.add_argument(
        "--under-force",
        nargs="+",
        type=nonneg_float("force in N"),
        metavar="N",
        help="forces pooled into Table 1's under-force block (default: every force > 0)",
    )
    t.add_argument("--heading-level", type=int, default=3, choices=range(1, 7))
    f = sub.add_parser("figures", help="success / tracking against force, PNG")
    _inputs(f)
    f.add_argument("--outdir", type=Path, default=Path("docs"), help="folder for the PNGs")
    f.add_argument("--prefix", default="eval", help="file names: PREFIX_success_vs_force.png, …")
    e = sub.add_parser("episode", help="one paired episode: tracking PNG and/or side-by-side .rrd")
    e.add_argument("--task", required=True)
    e.add_argument("--seed", type=nonneg_int, required=True)
    e.add_argument("--force", type=nonneg_float("force in N"), default=30.0, metavar="N")
    e.add_argument("--controller", nargs="+", default=["ik", "ik_dob"], metavar="SPEC")
    e.add_argument("--operator", nargs="+", action="extend", default=[], metavar="KEY=VALUE")
    e.add_argument("--png", type=Path, metavar="FILE.png", help="tracking-error time series")
    e.add_argument("--save", type=Path, metavar="FILE.rrd", help="side-by-side Rerun recording")
    e.add_argument("--no-meshes", action="store_true", help="collision primitives, not meshes")
    c = sub.add_parser("curve", help="learning curve from a JSON-lines log")
    c.add_argument("log", type=Path, metavar="LOG.jsonl")
    c.add_argument("--out", type=Path, required=True, metavar="FILE.png")
    c.add_argument("--x", default="step", help="key of the x axis (default: step)")
    c.add_argument("--y", nargs="+", default=["success", "tracking_cm"], help="keys to plot")
    return p


def _inputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", type=Path, metavar="PATH", help="JSON files or folders")
    p.add_argument("--controllers", nargs="+", metavar="LABEL", help="only these rows")


def _write(path: Path, text: str) -> None:
    """``text`` into ``path`` atomically; a fallback file if that fails (SavedElsewhere)."""
    from teleop_data.fileio import save_text

    save_text(path, text)


_OUTPUTS = {
    "tables": (("out", "--out"), ("insert", "--insert")),
    "figures": (),
    "episode": (("png", "--png"), ("save", "--save")),
    "curve": (("out", "--out"),),
}
"""The file outputs of each subcommand (attribute, flag), checked before any work."""


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output of ``args`` proved writable (FileProblem otherwise)."""
    from teleop_data.fileio import check_output_dir, check_output_file

    for attr, flag in _OUTPUTS[args.command]:
        if getattr(args, attr) is not None:
            check_output_file(getattr(args, attr), flag)
    if args.command == "figures":
        check_output_dir(args.outdir, "--outdir")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    from reporting.tables import ReportError
    from teleop_data.fileio import FileProblem

    args = build_parser().parse_args(argv)
    try:
        _check_outputs(args)
    except FileProblem as e:
        return fail(PROG, str(e), 2)
    try:
        return {"tables": _tables, "figures": _figures, "episode": _episode, "curve": _curve}[
            args.command
        ](args)
    except ReportError as e:
        return fail(PROG, str(e), 1)
    except OSError as e:  # a write that failed after the checks (SavedElsewhere names the copy)
        return fail(PROG, str(e), 1)


def _tables(args: argparse.Namespace) -> int:
    from reporting.tables import build_report, insert_block, load_cells, markers

    res = load_cells(args.inputs).select(args.controllers)
    text = build_report(res, args.baseline, args.under_force, args.heading_level)
    if args.insert is not None:
        markers(args.name)  # a bad name fails before anything is read or written
        old = args.insert.read_text(encoding="utf-8") if args.insert.exists() else ""
        _write(args.insert, insert_block(old, args.name, text))
        print(f"wrote block {args.name!r} into {args.insert}", file=sys.stderr)
    if args.out is not None:
        _write(args.out, text)
        print(f"wrote {args.out}", file=sys.stderr)
    if args.out is None and args.insert is None:
        sys.stdout.write(text)
    return 0


def _figures(args: argparse.Namespace) -> int:
    from reporting.figures import force_sweep_figure
    from reporting.tables import load_cells

    res = load_cells(args.inputs).select(args.controllers)
    for key, name in (("success", "success"), ("tracking_error_cm", "tracking")):
        out = force_sweep_figure(res, key, args.outdir / f"{args.prefix}_{name}_vs_force.png")
        print(f"wrote {out}", file=sys.stderr)
    return 0


def _episode(args: argparse.Namespace) -> int:
    from teleop_data.contract import TASKS
    from teleop_data.evaluation import controller_spec_error, split_label
    from teleop_data.operators.overrides import parse_overrides

    if args.task not in TASKS:
        return fail(PROG, f"unknown task {args.task!r}; valid: {', '.join(TASKS)}", 2)
    for entry in args.controller:
        if (err := controller_spec_error(split_label(entry)[1])) is not None:
            return fail(PROG, err, 2)
    if args.png is None and args.save is None:
        return fail(
            PROG, "episode: nothing to write; give --png FILE.png and/or --save FILE.rrd", 2
        )
    if args.save is not None and args.save.suffix != ".rrd":
        return fail(PROG, f"--save must end in .rrd, got {args.save}", 2)
    try:
        operator = parse_overrides(args.operator)
    except ValueError as e:
        return fail(PROG, str(e), 2)
    from reporting.episode import save_side_by_side, trace_episode, tracking_figure

    episodes = [
        trace_episode(c, args.task, args.seed, args.force, operator) for c in args.controller
    ]
    for ep in episodes:
        err = ep.tracking_cm()
        print(
            f"{ep.label}: success {ep.success}, {ep.view.n} ticks, mean tracking "
            f"{_nanmean(err):.2f} cm",
            file=sys.stderr,
        )
    if args.png is not None:
        print(f"wrote {tracking_figure(episodes, args.png)}", file=sys.stderr)
    if args.save is not None:
        path = save_side_by_side(episodes, args.save, meshes=not args.no_meshes)
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _nanmean(x) -> float:
    import numpy as np

    return float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")


def _curve(args: argparse.Namespace) -> int:
    from reporting.figures import learning_curve_figure

    try:
        out = learning_curve_figure(args.log, args.out, x=args.x, ys=tuple(args.y))
    except (OSError, ValueError) as e:
        return fail(PROG, str(e), 1)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

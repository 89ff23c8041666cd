"""Console scripts ``convert-sessions`` and ``inspect-episode``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from teleop_data.cli.argtypes import nonneg_float, positive_float

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

CONVERT_DESCRIPTION = """\
Convert recorded teleoperation sessions (episode_*.mcap files written by record-session) into a
LeRobot v3 dataset with the project's observation/action contract: observation.vr (14),
observation.state (28), observation.task (6), observation.hand (14: palm poses by forward
kinematics of the joint positions), observation.environment_state (16), action (28:
joint targets and feed-forward torques as the PD received them, after the safety layer), and the
privileged extras privileged.wrench (12), privileged.hand_pose (14), privileged.dynamics (9).

Folders are searched recursively. Saved episodes are converted; discarded ones never; failed
(timeout, interrupted, marked fail) and recovered ones only with their flag. Each episode is
resampled onto a fixed grid at --fps (a divisor of the 50 Hz control rate). A gap in the ticks
longer than --max-gap splits the episode; pieces shorter than --min-episode are dropped; both are
reported. The dataset is built next to --root and renamed into place only when complete;
provenance per episode (source file, SHA-256, outcome, seed, ...) goes to meta/provenance.jsonl.
"""

CONVERT_EPILOG = """\
examples:
  convert-sessions recordings/ --root datasets/g1_teleop --repo-id local/g1_teleop --fps 50
  convert-sessions recordings/day2 --root datasets/g1_teleop --repo-id local/g1_teleop --append
  convert-sessions recordings/ --root datasets/g1_10hz --repo-id local/g1_10hz --fps 10 \\
      --include-failed --overwrite

Reading it back offline: HF_HUB_OFFLINE=1, then
  LeRobotDataset("local/g1_teleop", root="datasets/g1_teleop")
  lerobot-dataset-viz --repo-id local/g1_teleop --root datasets/g1_teleop --episode-index 0
Exit status: 0 done (also when --append found nothing new), 1 conversion failed (the message
names the file; the dataset at --root is unchanged), 2 bad arguments or a missing input (also
an input folder without episode files).
"""


def convert_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="convert-sessions",
        description=CONVERT_DESCRIPTION,
        epilog=CONVERT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_dataset_options(p)
    _add_selection_options(p)
    _add_resampling_options(p)
    _add_run_options(p)
    return p


def _add_dataset_options(p: argparse.ArgumentParser) -> None:
    """convert-sessions' inputs and the dataset: folder, repo id, frame rate, append or
    overwrite."""
    p.add_argument(
        "inputs",
        nargs="+",
        type=Path,
        metavar="RECORDINGS",
        help="session folders (searched recursively) or episode .mcap files",
    )
    p.add_argument(
        "--root",
        type=Path,
        required=True,
        metavar="DIR",
        help="dataset folder to create (or to append to with --append)",
    )
    p.add_argument(
        "--repo-id",
        default="local/g1_teleop",
        metavar="OWNER/NAME",
        help="LeRobot repo id of the dataset (default: local/g1_teleop)",
    )
    p.add_argument(
        "--fps",
        type=int,
        default=50,
        help="dataset frame rate, a divisor of the 50 Hz control rate (default: 50)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--append",
        action="store_true",
        help="add episodes not yet in the dataset at --root (by SHA-256)",
    )
    mode.add_argument(
        "--overwrite",
        action="store_true",
        help="rebuild the dataset at --root from these recordings",
    )


def _add_selection_options(p: argparse.ArgumentParser) -> None:
    """Which episodes beyond the saved ones are converted."""
    p.add_argument(
        "--include-failed",
        action="store_true",
        help="also convert failed episodes (timeout, interrupted, marked fail)",
    )
    p.add_argument(
        "--include-recovered",
        action="store_true",
        help="also convert episodes recovered after a crash",
    )


def _add_resampling_options(p: argparse.ArgumentParser) -> None:
    """Gaps bridged and pieces kept when resampling onto the dataset grid."""
    p.add_argument(
        "--max-gap",
        type=positive_float("time in s"),
        default=0.04,
        metavar="S",
        help="longest gap between recorded ticks that is bridged by interpolation; "
        "longer gaps split the episode (default: 0.04 s = one missing tick)",
    )
    p.add_argument(
        "--min-episode",
        type=nonneg_float("time in s"),
        default=1.0,
        metavar="S",
        help="drop pieces shorter than this after a split (default: 1.0 s)",
    )


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """Bad files, the writer, the action source and the output."""
    p.add_argument(
        "--skip-bad",
        action="store_true",
        help="skip unreadable or corrupt files with a message instead of stopping",
    )
    p.add_argument(
        "--writer",
        choices=("direct", "lerobot"),
        default="direct",
        help="direct: this package's LeRobot v3 writer (default, ~20x faster); lerobot: "
        "LeRobot's own add_frame + save_episode (same dataset, for reference)",
    )
    p.add_argument(
        "--action-source",
        choices=("executed", "expert"),
        default="executed",
        help="what `action` holds: executed (default: the joint targets and τ_ff the PD "
        "received, after the safety layer) or expert (the DAgger labels of files recorded with "
        "`record-session --expert SPEC`; a file without labels stops the conversion, or is "
        "skipped with --skip-bad)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is shown only when stderr is a terminal)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print only errors and the summary")


def convert_main(argv: list[str] | None = None) -> int:
    """``convert-sessions``: see ``convert-sessions --help``."""
    args = convert_parser().parse_args(argv)
    missing = [p for p in args.inputs if not p.exists()]
    if missing:
        print(f"convert-sessions: {missing[0]}: no such folder or file", file=sys.stderr)
        return EXIT_USAGE
    from conversions.errors import ConversionError
    from conversions.verify import verify_existing
    from teleop_data.fileio import FileProblem, check_output_folder_beside

    try:
        check_output_folder_beside(args.root, "--root")  # built beside it, renamed into place
    except FileProblem as e:
        print(f"convert-sessions: {e}", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.append:
            verify_existing(args.root)  # a damaged dataset is refused within a second
    except ConversionError as e:
        print(f"convert-sessions: {e}", file=sys.stderr)
        return EXIT_FAILED
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local dataset never needs the hub
    from conversions.dataset import ConvertConfig, convert_sessions
    from conversions.errors import ConversionError, NoInputError
    from conversions.frames import ResampleConfig

    def err(msg: str) -> None:
        print(f"convert-sessions: {msg}", file=sys.stderr)

    try:
        config = ConvertConfig(
            root=args.root,
            repo_id=args.repo_id,
            resample=ResampleConfig(
                fps=args.fps, max_tick_gap_s=args.max_gap, min_piece_s=args.min_episode
            ),
            append=args.append,
            overwrite=args.overwrite,
            include_failed=args.include_failed,
            include_recovered=args.include_recovered,
            skip_bad=args.skip_bad,
            writer=args.writer,
            action_source=args.action_source,
            progress=not (args.no_progress or args.quiet) and sys.stderr.isatty(),
        )
        if config.resample.fps > 50 or 50 % config.resample.fps:
            raise ValueError(
                f"--fps {args.fps} does not divide the 50 Hz control rate; use one of "
                "50, 25, 10, 5, 2, 1"
            )
    except ValueError as e:
        err(str(e))
        return EXIT_USAGE
    say = (lambda _m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    try:
        report = convert_sessions(args.inputs, config, log=say)
    except NoInputError as e:  # an input folder without episode files: as a missing input
        err(str(e))
        return EXIT_USAGE
    except ConversionError as e:
        err(str(e))
        return EXIT_FAILED
    except KeyboardInterrupt:
        err("interrupted; the dataset at --root is unchanged")
        return 130
    if not args.quiet:
        for s in report.skipped:
            print(f"skipped {s.path}: {s.reason}", file=sys.stderr)
    print(report.summary())
    return EXIT_OK


# ----------------------------------------------------------------------------- inspect
INSPECT_DESCRIPTION = """\
Open one episode in Rerun: an MCAP episode file (body poses from /tf) or an episode of a converted
LeRobot dataset (body poses by forward kinematics of observation.state with the task's scene).
Shows the G1 meshes moving, target and actual palm poses with their traces, joint position,
velocity and torque plots, external forces as arrows, the episode's events as a text log, on two
timelines: "frame" (tick or dataset frame index) and "time" (seconds of sim time).
Without --save it spawns the Rerun viewer.
"""

INSPECT_EPILOG = """\
examples:
  inspect-episode recordings/episode_000003.mcap
  inspect-episode datasets/g1_teleop --episode 2 --save episode2.rrd
  rerun episode2.rrd                       # open a saved recording later
Offline, set MENAGERIE_ROOT to a folder holding unitree_g1/ (CI: ../shared/menagerie).
Exit status: 0 done, 1 the episode could not be read, 2 bad arguments.
"""


def inspect_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-episode",
        description=INSPECT_DESCRIPTION,
        epilog=INSPECT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "path", type=Path, metavar="PATH", help="an episode .mcap file, or a LeRobot dataset folder"
    )
    p.add_argument(
        "--episode",
        type=int,
        default=0,
        metavar="N",
        help="dataset episode index (default: 0; ignored for an .mcap file)",
    )
    p.add_argument(
        "--repo-id",
        default=None,
        metavar="OWNER/NAME",
        help="repo id of the dataset (default: local/<folder name>)",
    )
    p.add_argument(
        "--save",
        type=Path,
        default=None,
        metavar="OUT.rrd",
        help="write a Rerun recording instead of spawning the viewer",
    )
    p.add_argument(
        "--no-meshes",
        action="store_true",
        help="draw the robot's collision primitives instead of its visual meshes",
    )
    return p


def inspect_main(argv: list[str] | None = None) -> int:
    """``inspect-episode``: see ``inspect-episode --help``."""
    args = inspect_parser().parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from conversions.errors import ConversionError
    from conversions.rerun_view import InspectConfig, inspect_episode

    def err(msg: str) -> None:
        print(f"inspect-episode: {msg}", file=sys.stderr)

    if not args.path.exists():
        err(f"{args.path}: no such file or folder")
        return EXIT_USAGE
    if args.save is not None and args.save.suffix != ".rrd":
        err(f"--save {args.save}: the file name must end in .rrd")
        return EXIT_USAGE
    if args.save is not None:
        from teleop_data.fileio import FileProblem, check_output_file

        try:
            check_output_file(args.save, "--save")  # before the episode is read and drawn
        except FileProblem as e:
            err(str(e))
            return EXIT_USAGE
    if args.episode < 0:
        err(f"--episode must be ≥ 0, got {args.episode}")
        return EXIT_USAGE
    try:
        cfg = InspectConfig(
            path=args.path,
            episode=args.episode,
            repo_id=args.repo_id,
            save=args.save,
            meshes=not args.no_meshes,
        )
    except ValueError as e:
        err(str(e))
        return EXIT_USAGE
    try:
        summary = inspect_episode(cfg)
    except ConversionError as e:
        err(str(e))
        return EXIT_FAILED
    print(summary)
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(convert_main())

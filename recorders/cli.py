"""Console scripts: ``record-session``, ``recover-session``, ``replay-session``.

Heavy imports (MuJoCo, mink) happen only after the arguments parse, so ``--help`` and argument
errors are instant.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from teleop_data.cli.argtypes import (
    fail,
    nonneg_float,
    nonneg_int,
    port,
    positive_float,
    positive_int,
)
from teleop_data.contract import TASKS

RECORD_DESCRIPTION = """\
Run a teleoperation session of the Unitree G1's arms in MuJoCo and record every episode to its
own MCAP file (protobuf; Foxglove schemas for what viewers draw, teleop.v1 for the control tick,
commands, MuJoCo state, wrenches, controller input and episode events), plus manifest.json.

Defaults: the scripted human-like operator drives IK+PD, headless, faster than real time. The
episode controls come from the input: A save, B discard, X mark success, Y mark fail (the
scripted operator presses A at the end of its task; with a human input the terminal keys s, d, y,
n press them). Files are written as episode_NNNNNN.mcap.part and renamed when the episode ends;
.part files left by a crash are recovered first (see recover-session).
"""

RECORD_EPILOG = """\
examples:
  record-session --task pick_place --episodes 3 --out recordings/
  record-session --task door --force 30 --controller ik_gravity --seed 100 --episodes 20
  record-session --task bimanual_insert --viewer --realtime
  record-session --input webxr --task pick_place --episodes 5   # a Quest 3: docs/webxr.md
  record-session --robot dds --interface enp3s0 --input webxr    # a G1: docs/robot.md
  record-session --robot dds --interface lo --domain 7           # against `sim-robot`

Ctrl-C (SIGINT) or SIGTERM ends the current episode cleanly (outcome "interrupted") and stops;
a second Ctrl-C (more than 1 s after the first) stops at once and the unfinished file is
recovered at the next start.
A thumbstick click on either controller is the e-stop: the episode ends as "interrupted", a
robot's arms ramp out (weight to 0), the file is finished and the session stops (exit 0).
Offline, set MENAGERIE_ROOT to a folder holding unitree_g1/ (CI: ../shared/menagerie).
Exit status: 0 done, 1 runtime failure (robot model, robot link, writer, disk), 2 bad arguments
or output folder, 130 interrupted by SIGINT, 143 by SIGTERM.
"""


# ----------------------------------------------------------------------------- record-session
def build_record_parser() -> argparse.ArgumentParser:
    """The ``record-session`` argument parser."""
    p = argparse.ArgumentParser(
        prog="record-session",
        description=RECORD_DESCRIPTION,
        epilog=RECORD_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_session_options(p)
    _add_control_options(p)
    _add_pacing_options(p)
    _add_recorder_options(p.add_argument_group("recorder"))
    _add_robot_options(p.add_argument_group("robot (see docs/robot.md)"))
    _add_webxr_options(p.add_argument_group("webxr (with --input webxr; see docs/webxr.md)"))
    p.add_argument("--verbose", action="store_true", help="show the safety layer's warnings")
    return p


def _add_session_options(p: argparse.ArgumentParser) -> None:
    """record-session's task, episode count and output folder."""
    p.add_argument(
        "--task", default="pick_place", help=f"one of {', '.join(TASKS)} (default: pick_place)"
    )
    p.add_argument(
        "--episodes", type=positive_int, default=1, metavar="N", help="episodes (default: 1)"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("recordings"),
        metavar="DIR",
        help="output folder, created if missing (default: recordings/)",
    )


def _add_control_options(p: argparse.ArgumentParser) -> None:
    """Who drives: the controller, the DAgger expert and its share, the input, the force."""
    p.add_argument(
        "--controller",
        default="ik",
        metavar="SPEC",
        help="ik | ik_gravity | ik_dob | policy:PATH (a LeRobot pretrained_model folder; int8 "
        "on CPU by default, @float32 for fp32); default: ik",
    )
    p.add_argument(
        "--expert",
        default=None,
        metavar="SPEC",
        help="DAgger labels: also run this controller (ik | ik_gravity | ik_dob | policy:PATH) on "
        "every tick's observation and record its command (ControlTick expert_q_command, "
        "expert_tau_ff); it is told the executed command each tick, so a stateful IK expert "
        "labels from the trajectory actually driven (default: no labels)",
    )
    p.add_argument(
        "--beta",
        type=nonneg_float("beta"),
        default=0.0,
        metavar="B",
        help="with --expert: probability in [0, 1] that the expert, not --controller, drives an "
        "episode (drawn once per episode from its seed; recorded as the episode's `driver`); "
        "default: 0 (--controller always drives)",
    )
    p.add_argument(
        "--input",
        default="scripted",
        metavar="SOURCE",
        help="scripted (the task's scripted operator) | webxr (a Quest 3, or any browser, "
        "through the page this serves: docs/webxr.md); default: scripted",
    )
    p.add_argument(
        "--force",
        type=nonneg_float("force in N"),
        nargs="+",
        default=[0.0],
        metavar="N",
        help="external force magnitude at each palm, newtons; several levels: episode i runs "
        "at the (i mod count)-th, with the force profile evaluate --force draws for that level "
        "and seed (default: 0)",
    )


def _add_pacing_options(p: argparse.ArgumentParser) -> None:
    """The seeds, wall-clock pacing and the viewer."""
    p.add_argument(
        "--seed", type=nonneg_int, default=0, help="episode i uses seed SEED+i (default: 0)"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace the ticks to the wall clock (always on for a human input)",
    )
    p.add_argument(
        "--viewer", action="store_true", help="show MuJoCo's passive viewer (needs a display)"
    )


def _add_recorder_options(g: argparse._ArgumentGroup) -> None:
    """The ``recorder`` group: queue, flushing, free space, status lines, recovery."""
    g.add_argument(
        "--queue-size",
        type=positive_int,
        default=2048,
        metavar="SLOTS",
        help="recorder queue capacity in items (one tick each; default: 2048 ≈ 41 s at 50 Hz); "
        "full queue: ticks are dropped and counted",
    )
    g.add_argument(
        "--flush-interval",
        type=positive_float("flush interval in s"),
        default=1.0,
        metavar="S",
        help="flush to the OS at least this often, in wall and in sim time (default: 1); about "
        "what a crash can lose",
    )
    g.add_argument(
        "--min-free-mb",
        type=nonneg_float("free space in MiB"),
        default=200.0,
        metavar="MB",
        help="refuse to start with less free space in DIR; stop cleanly below a quarter of it "
        "(default: 200)",
    )
    g.add_argument(
        "--status-interval",
        type=nonneg_float("status interval in s"),
        default=2.0,
        metavar="S",
        help="seconds between status lines when not on a terminal; 0: every tick (default: 2)",
    )
    g.add_argument(
        "--no-recover",
        action="store_true",
        help="leave .part files of earlier crashes alone (default: recover them first)",
    )


def _add_robot_options(r: argparse._ArgumentGroup) -> None:
    """The ``robot`` group: sim or DDS, and the DDS link."""
    r.add_argument(
        "--robot",
        default="sim",
        choices=("sim", "dds"),
        help="sim: the MuJoCo G1 (default); dds: a G1 (or sim-robot) over DDS, commanded on "
        "rt/arm_sdk, measured from rt/lowstate, paced to the wall clock",
    )
    r.add_argument(
        "--interface",
        metavar="IF",
        help="with --robot dds: the network interface facing the robot, by name or address "
        "(lo: loopback only; default: CycloneDDS's choice or CYCLONEDDS_URI)",
    )
    r.add_argument(
        "--domain",
        type=nonneg_int,
        default=0,
        metavar="ID",
        help="with --robot dds: the DDS domain id (default: 0, the G1's)",
    )
    r.add_argument(
        "--dry-run",
        action="store_true",
        help="with --robot dds: publish nothing; log each command that would have been sent",
    )


def _add_webxr_options(w: argparse._ArgumentGroup) -> None:
    """The ``webxr`` group: where the page is served and its certificate."""
    w.add_argument(
        "--host",
        metavar="ADDR",
        help="interface to serve the page on (default: 127.0.0.1); anything else, e.g. 0.0.0.0 "
        "for the LAN, requires the random token in the printed URL",
    )
    w.add_argument("--port", type=port, metavar="PORT", help="HTTPS port (default: 8443; 0: any)")
    w.add_argument("--cert", type=Path, metavar="PEM", help="your own TLS certificate (with --key)")
    w.add_argument("--key", type=Path, metavar="PEM", help="its private key (with --cert)")
    w.add_argument(
        "--cert-dir",
        type=Path,
        metavar="DIR",
        help="where the self-signed certificate is made once and kept "
        "(default: ~/.config/g1-teleop/webxr)",
    )


def _webxr_options(args: argparse.Namespace) -> dict:
    """The --input webxr options that were given (as WebXRConfig fields)."""
    names = ("host", "port", "cert", "key", "cert_dir")
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def _session_config(args: argparse.Namespace, input_options: dict, robot):
    """The SessionConfig of record-session's arguments (ValueError names a bad field)."""
    from recorders.recorder import RecorderConfig
    from recorders.session import SessionConfig

    return SessionConfig(
        task=args.task,
        episodes=args.episodes,
        out=args.out,
        controller=args.controller,
        expert=args.expert,
        beta=args.beta,
        input=args.input,
        force_n=tuple(args.force),
        seed=args.seed,
        realtime=args.realtime,
        viewer=args.viewer,
        min_free_mb=args.min_free_mb,
        status_interval_s=args.status_interval,
        recover=not args.no_recover,
        verbose=args.verbose,
        recorder=RecorderConfig(queue_slots=args.queue_size, flush_interval_s=args.flush_interval),
        input_options=input_options,
        robot=robot,
    )


def record_main(argv: list[str] | None = None) -> int:
    """``record-session``; returns the exit status (argument errors exit 2 via argparse)."""
    prog = "record-session"
    args = build_record_parser().parse_args(argv)
    from recorders.storage import OutputDirError, prepare_output_dir
    from teleop_data.contract import validate_task

    # The cheap checks first, before MuJoCo and mink load (RecordSession repeats them).
    input_options = _webxr_options(args)
    try:
        validate_task(args.task)
        if input_options:
            if args.input != "webxr":
                flags = ", ".join("--" + k.replace("_", "-") for k in input_options)
                raise ValueError(f"{flags}: only with --input webxr")
            from recorders.webxr.config import WebXRConfig

            WebXRConfig(**input_options)
        prepare_output_dir(args.out, int(args.min_free_mb * 2**20))
    except (ValueError, OutputDirError) as e:
        # WebXRConfig names its fields: say the flags instead.
        text = re.sub(r"WebXRConfig\.(\w+)", lambda m: "--" + m[1].replace("_", "-"), str(e))
        return fail(prog, text, 2)
    from recorders.robots import RobotChoice

    try:
        robot = RobotChoice(args.robot, args.domain, args.interface, args.dry_run)
    except ValueError as e:
        return fail(prog, str(e).removeprefix("RobotChoice: ").removeprefix("RobotChoice."), 2)
    try:  # MuJoCo's import runs a subprocess: no file descriptor left is one line too
        from recorders.recorder import RecorderError
        from recorders.session import RecordSession, SessionError
    except OSError as e:
        return fail(prog, f"cannot start: {e.strerror or e}; raise the open-file limit", 1)

    try:
        config = _session_config(args, input_options, robot)
    except ValueError as e:
        return fail(prog, str(e).removeprefix("SessionConfig."), 2)
    from teleop_data.robot import RobotModelError
    from teleop_data.robot_dds.errors import RobotLinkError

    session = RecordSession(config)
    try:
        result = session.run()
    except (OutputDirError, SessionError, ValueError, NotImplementedError) as e:
        return fail(prog, str(e), 2)
    except (RecorderError, RobotModelError, RobotLinkError, OSError) as e:
        return fail(prog, str(e), 1)
    except KeyboardInterrupt as e:
        # e.g. stopped while waiting for the operator (no episode file open yet), or twice
        name = session.stop_request or getattr(e, "signal_name", None)
        code = 143 if name == "SIGTERM" else 130
        return fail(prog, "interrupted; an unfinished episode is recovered at the next start", code)
    saved = sum(e.outcome == "save" for e in result.episodes)
    print(
        f"{len(result.episodes)} episode(s) in {config.out} ({saved} saved)"
        + (f", {len(result.recovered)} recovered first" if result.recovered else "")
        + (f"; stopped by {result.stopped_by}" if result.stopped_by else "")
    )
    if (result.stopped_by or "").startswith("e-stop"):
        return 0  # the operator's e-stop (a thumbstick click): a clean stop
    return {None: 0, "SIGINT": 130, "SIGTERM": 143}.get(result.stopped_by, 1)


# ----------------------------------------------------------------------------- recover-session
def build_recover_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="recover-session",
        description="Recover unfinished episode files (*.mcap.part) in a recording folder: each "
        "is read up to its first broken chunk and rewritten as a valid .mcap with an "
        "EpisodeEvent RECOVERED; manifest.json marks it recovered. record-session does this "
        "at start too.",
        epilog="Exit status: 0 done (also when there was nothing to recover), 1 a file could not "
        "be recovered, 2 bad arguments.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="the recording folder")
    p.add_argument(
        "--rebuild-manifest",
        action="store_true",
        help="also rebuild manifest.json from the episode files' own metadata",
    )
    return p


def recover_main(argv: list[str] | None = None) -> int:
    """``recover-session DIR``."""
    prog = "recover-session"
    args = build_recover_parser().parse_args(argv)
    from recorders.manifest import Manifest
    from recorders.recovery import recover_folder
    from recorders.storage import FolderLock, OutputDirError

    folder: Path = args.dir
    if not folder.is_dir():
        return fail(prog, f"{folder} is not a folder", 2)
    try:
        with FolderLock(folder):
            manifest = Manifest.rebuild(folder) if args.rebuild_manifest else Manifest.load(folder)
            results = recover_folder(folder, manifest)  # reconciles the manifest first
            for note in manifest.notes:
                print(f"manifest: {note}", file=sys.stderr)
            if args.rebuild_manifest:
                manifest.save()
    except OutputDirError as e:
        return fail(prog, str(e), 2)
    except Exception as e:
        return fail(prog, f"{type(e).__name__}: {e}", 1)
    for r in results:
        print(r.describe())
    if not results:
        print(f"nothing to recover in {folder}")
    return 0


# ----------------------------------------------------------------------------- replay-session
def build_replay_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="replay-session",
        description="Re-simulate a recorded episode from its initial MuJoCo state and its "
        "recorded commands (joint targets, feed-forward torques, grippers) and print the "
        "largest deviation from the recorded joint trajectory.",
        epilog="Exit status: 0 deviation within --tolerance, 1 above it (or a different model), "
        "2 the file cannot be replayed.",
    )
    p.add_argument("file", type=Path, metavar="FILE", help="an episode_NNNNNN.mcap file")
    p.add_argument("--viewer", action="store_true", help="show the replay in MuJoCo's viewer")
    p.add_argument("--realtime", action="store_true", help="pace the replay to the wall clock")
    p.add_argument(
        "--tolerance",
        type=positive_float("tolerance in rad"),
        default=1e-6,
        metavar="RAD",
        help="largest joint deviation accepted (default: 1e-6)",
    )
    return p


def replay_main(argv: list[str] | None = None) -> int:
    """``replay-session FILE``."""
    from recorders.viewer import display_available

    prog = "replay-session"
    args = build_replay_parser().parse_args(argv)
    if not args.file.is_file():
        return fail(prog, f"{args.file} is not a file", 2)
    if args.viewer and not display_available():
        return fail(prog, "--viewer needs a display (DISPLAY and WAYLAND_DISPLAY are unset)", 2)
    from recorders.replay import ReplayError, replay_episode
    from teleop_data.robot import RobotModelError

    try:
        report = replay_episode(args.file, viewer=args.viewer, realtime=args.realtime)
    except (ReplayError, ValueError) as e:
        return fail(prog, str(e), 2)
    except RobotModelError as e:
        return fail(prog, str(e), 1)
    print(report.describe(args.tolerance))
    return 0 if report.ok(args.tolerance) else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(record_main())

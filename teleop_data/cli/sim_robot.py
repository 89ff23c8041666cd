"""``sim-robot``: the project's MuJoCo G1 as a DDS node on ``rt/arm_sdk`` / ``rt/lowstate``.

Heavy imports (MuJoCo, CycloneDDS) happen after the arguments parse.
"""

from __future__ import annotations

import argparse
import sys

from teleop_data.cli.argtypes import nonneg_int, positive_float
from teleop_data.contract import TASKS

DESCRIPTION = """\
Serve the project's MuJoCo G1 (arms) as a DDS node the way a G1 serves its arms: subscribe to
rt/arm_sdk (unitree_hg LowCmd_), blend the command with the robot's own arm controller by the
weight in motor_cmd[29].q, apply the PD and publish rt/lowstate (unitree_hg LowState_) at
--rate Hz. With it `record-session --robot dds` runs end to end on one machine (docs/robot.md).
The whole task scene is simulated (laid out with --seed); sim-only topics, never on a G1, carry
its state to the loop's twin (sim/scene) and the loop's gripper closures to it (sim/grippers).
"""

EPILOG = """\
examples:
  sim-robot --interface lo --domain 7                # then, in another shell:
  record-session --robot dds --interface lo --domain 7 --task pick_place

Ctrl-C (SIGINT) or SIGTERM stops it. Exit status: 0 stopped or --duration reached, 1 runtime
failure (robot model, DDS), 2 bad arguments, 130/143 interrupted before serving.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim-robot",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--task",
        default="pick_place",
        help=f"scene, one of {', '.join(TASKS)} (default: pick_place)",
    )
    p.add_argument(
        "--interface",
        default=None,
        metavar="IF",
        help="network interface (name or address) for DDS; lo or 127.0.0.1: loopback only "
        "(default: CycloneDDS's choice, or CYCLONEDDS_URI)",
    )
    p.add_argument("--domain", type=nonneg_int, default=0, metavar="ID", help="DDS domain (0)")
    p.add_argument(
        "--rate",
        type=positive_float("rate in Hz"),
        default=500.0,
        metavar="HZ",
        help="state and physics rate (default: 500)",
    )
    p.add_argument("--seed", type=nonneg_int, default=0, help="scene layout seed (default: 0)")
    p.add_argument(
        "--duration",
        type=positive_float("duration in s"),
        default=None,
        metavar="S",
        help="stop after this many seconds (default: run until stopped)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``sim-robot``; returns the exit status."""
    args = build_parser().parse_args(argv)
    from teleop_data.cli.signals import EXIT_CODES, signal_name, stop_on_signals

    with stop_on_signals():
        try:
            return _serve(args)
        except KeyboardInterrupt as e:
            print(f"sim-robot: stopped by {signal_name(e)}", file=sys.stderr)
            return EXIT_CODES[signal_name(e)]


def _serve(args: argparse.Namespace) -> int:
    from teleop_data.contract import validate_task
    from teleop_data.robot import RobotModelError
    from teleop_data.robot_dds.sim_robot import SimRobot, SimRobotConfig
    from teleop_data.robot_dds.transport import DdsConfig

    try:
        validate_task(args.task)
        dds = DdsConfig(domain=args.domain, interface=args.interface)
        config = SimRobotConfig(task=args.task, rate_hz=args.rate, seed=args.seed, dds=dds)
    except ValueError as e:
        print(f"sim-robot: error: {e}", file=sys.stderr)
        return 2
    try:
        robot = SimRobot(config)
    except (RobotModelError, OSError) as e:
        print(f"sim-robot: error: {e}", file=sys.stderr)
        return 1
    print(
        f"sim-robot: {args.task} on DDS domain {args.domain} "
        f"({args.interface or 'default interface'}), rt/lowstate at {args.rate:g} Hz",
        file=sys.stderr,
        flush=True,
    )
    try:
        robot.run(args.duration)
    except KeyboardInterrupt:
        pass  # a stop: a clean exit
    finally:
        robot.close()
    print(
        f"sim-robot: {robot.steps} steps, {len(robot.applied)} commands applied, "
        f"{robot.rejected} rejected",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

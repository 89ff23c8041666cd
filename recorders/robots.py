"""Which robot a session drives: the MuJoCo sim (default) or a G1 over DDS.

Both are a :class:`teleop_data.sim.TeleopSim` to the loop (the seam); the DDS one,
:class:`teleop_data.robot_dds.backend.DdsRobot`, is built only when asked for, so a sim session
never imports CycloneDDS.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass

from teleop_data.robot_dds.guard import LinkSafetyConfig
from teleop_data.sim import TeleopSim

ROBOTS = ("sim", "dds")
LINK_LOGGER = "teleop_data.robot_dds"
"""The DDS link's logger (teleop_data.robot_dds.backend): holds, ramps, the dry run's lines."""


@dataclass(frozen=True)
class RobotChoice:
    """``robot``: sim | dds; for dds the DDS ``domain``, network ``interface`` (None:
    CycloneDDS's choice) and ``dry_run`` (publish nothing, log what would be sent)."""

    robot: str = "sim"
    domain: int = 0
    interface: str | None = None
    dry_run: bool = False

    def __post_init__(self) -> None:
        if self.robot not in ROBOTS:
            raise ValueError(
                f"RobotChoice.robot: unknown robot {self.robot!r}; valid: {', '.join(ROBOTS)}"
            )
        if self.robot == "sim" and (self.domain != 0 or self.interface or self.dry_run):
            raise ValueError(
                "RobotChoice: --domain, --interface and --dry-run drive a robot over DDS: "
                "add --robot dds"
            )
        if self.robot == "dds":
            from teleop_data.robot_dds.transport import DdsConfig

            DdsConfig(domain=self.domain, interface=self.interface)  # validates both

    @property
    def is_robot(self) -> bool:
        """Whether a physical (or DDS-served) robot is driven: paced to the wall clock."""
        return self.robot != "sim"

    def metadata(self) -> dict[str, str]:
        """What the episode metadata records about the robot."""
        if not self.is_robot:
            return {"robot": "sim"}

        return {
            "robot": self.robot,
            "robot_config": _json(dataclasses.asdict(self)),
            "link_safety": _json(dataclasses.asdict(LinkSafetyConfig())),
        }

    def make(self, task: str, gains, force):
        """The loop's robot for ``task``: a TeleopSim, or a DdsRobot on this choice's link."""
        if not self.is_robot:
            return TeleopSim(task, gains=gains, force=force)
        from teleop_data.robot_dds.backend import DdsRobot
        from teleop_data.robot_dds.transport import DdsConfig

        dds = DdsConfig(domain=self.domain, interface=self.interface)
        if self.dry_run:
            _show_dry_run_log()
        return DdsRobot(task, dds=dds, gains=gains, dry_run=self.dry_run)


def _show_dry_run_log() -> None:
    """The dry run's INFO lines (what would have been sent) go to stderr."""
    log = logging.getLogger(LINK_LOGGER)
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.INFO)


def _json(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=str)

"""Per-episode domain randomisation of the batched environment (all off by default).

Each range is a closed interval ``(lo, hi)``; an episode draws every parameter once, uniformly,
at its reset, and the values drawn are what ``privileged.dynamics`` reports (names in
:data:`teleop_data.contract.DYNAMICS_PARAMS`). The defaults are the nominal values, so a
default :class:`RandomizationConfig` changes nothing: the batched environment then reproduces
:class:`teleop_data.env.G1TeleopEnv` exactly.

:meth:`RandomizationConfig.paper` gives the ranges of the paper: link masses ±10 %, friction
0.5–1.25, PD gains ±10 %, joint damping ±20 %, object mass ±20 %, command latency 0–20 ms,
encoder noise ±0.01 rad.

What each parameter does (units: scales are dimensionless, s, rad):

- ``mass_scale``: every robot link's mass and rotational inertia are multiplied by it;
- ``friction``: every geom's sliding friction coefficient is multiplied by it;
- ``kp_scale`` / ``kd_scale``: the motor PD gains of all 14 arm joints are multiplied by them;
- ``damping_scale``: every joint's passive damping (fingers, door hinge, ...) is multiplied by it;
- ``object_mass_scale``: the task object's mass and inertia (box, rod, door panel) are
  multiplied by it; ``privileged.dynamics`` reports the resulting mass in kg;
- ``latency_s``: the episode's command reaches the motors ``k = round(latency / 4 ms)`` physics
  substeps late (0–5 substeps at 250 Hz); ``privileged.dynamics`` reports ``k · 4 ms``;
- ``encoder_noise_rad``: each tick, uniform noise in ±``noise`` is added to the joint positions
  of ``observation.state`` only (never to metrics, rewards or ``info``); the amplitude itself is
  drawn per episode from this range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

Range = tuple[float, float]

_SCALES = ("mass_scale", "friction", "kp_scale", "kd_scale", "damping_scale", "object_mass_scale")
_NONNEGATIVE = ("latency_s", "encoder_noise_rad")

MAX_LATENCY_S = 0.02
"""The command latency a :class:`RandomizationConfig` accepts (s): one control period."""


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges ``(lo, hi)`` of the per-episode parameters; the defaults are nominal (off)."""

    mass_scale: Range = (1.0, 1.0)
    friction: Range = (1.0, 1.0)
    kp_scale: Range = (1.0, 1.0)
    kd_scale: Range = (1.0, 1.0)
    damping_scale: Range = (1.0, 1.0)
    object_mass_scale: Range = (1.0, 1.0)
    latency_s: Range = (0.0, 0.0)
    encoder_noise_rad: Range = (0.0, 0.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(
                    f"RandomizationConfig.{f.name} must be a range (lo, hi), got {value!r}"
                ) from None
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"RandomizationConfig.{f.name} must be finite, got {(lo, hi)}")
            if lo > hi:
                raise ValueError(
                    f"RandomizationConfig.{f.name} must satisfy lo <= hi, got {(lo, hi)}: "
                    "swap the two values"
                )
            if f.name in _SCALES and lo <= 0.0:
                raise ValueError(
                    f"RandomizationConfig.{f.name} is a scale and must be > 0, got {(lo, hi)}"
                )
            if f.name in _NONNEGATIVE and lo < 0.0:
                raise ValueError(
                    f"RandomizationConfig.{f.name} must be >= 0, got {(lo, hi)} (a negative range)"
                )
            object.__setattr__(self, f.name, (lo, hi))
        if self.latency_s[1] > MAX_LATENCY_S + 1e-12:
            raise ValueError(
                f"RandomizationConfig.latency_s must be <= {MAX_LATENCY_S} s (one control "
                f"period), got {self.latency_s}"
            )

    @classmethod
    def paper(cls) -> RandomizationConfig:
        """The paper's ranges (see the module docstring)."""
        return cls(
            mass_scale=(0.9, 1.1),
            friction=(0.5, 1.25),
            kp_scale=(0.9, 1.1),
            kd_scale=(0.9, 1.1),
            damping_scale=(0.8, 1.2),
            object_mass_scale=(0.8, 1.2),
            latency_s=(0.0, 0.02),
            encoder_noise_rad=(0.0, 0.01),
        )

    @property
    def active(self) -> bool:
        """True when any parameter is not its nominal value."""
        return self != RandomizationConfig()

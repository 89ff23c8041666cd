"""``KEY=VALUE`` overrides of the scripted operator's settings (``evaluate --operator``).

Keys are the fields of :class:`~teleop_data.operators.base.OperatorConfig`. A range field
(``speed_mps``, ``reaction_delay_s``, ``latency_s``, ``tremor_hz``, ``tremor_amp_m``,
``overshoot_m``: each episode draws uniformly from [lo, hi]) takes ``LO,HI`` or one number for a
fixed value; ``rates_hz`` takes one or more comma-separated rates; every other field one number.
The overridden config is validated like the defaults (:meth:`OperatorConfig.__post_init__`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping

from teleop_data.operators.base import OperatorConfig

OperatorValue = float | tuple[float, ...]


def operator_defaults() -> dict[str, OperatorValue]:
    """Every overridable field of :class:`OperatorConfig` with its default, in field order."""
    return {f.name: getattr(OperatorConfig(), f.name) for f in dataclasses.fields(OperatorConfig)}


def _valid_keys() -> str:
    return ", ".join(f"{k} (default {_show(v)})" for k, v in operator_defaults().items())


def _show(v: OperatorValue) -> str:
    return ",".join(f"{x:g}" for x in v) if isinstance(v, tuple) else f"{v:g}"


def _number(key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"--operator {key}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"--operator {key}: {text!r} is not a finite number")
    return v


def parse_value(key: str, text: str) -> OperatorValue:
    """The value of field ``key`` written as ``text`` (see the module docstring).

    Raises ValueError naming the key, the value and what was expected.
    """
    defaults = operator_defaults()
    if key not in defaults:
        raise ValueError(f"--operator: unknown key {key!r}; valid keys: {_valid_keys()}")
    default = defaults[key]
    if not isinstance(default, tuple):
        return _number(key, text.strip())
    parts = [p.strip() for p in text.split(",")]
    values = tuple(_number(key, p) for p in parts)
    if key == "rates_hz":
        return values
    if len(values) == 1:
        return (values[0], values[0])
    if len(values) != 2:
        raise ValueError(
            f"--operator {key}: expected LO,HI or one number, got {text!r} ({len(values)} values)"
        )
    return values


def parse_overrides(items: Iterable[str]) -> dict[str, OperatorValue]:
    """``["KEY=VALUE", …]`` → ``{key: value}`` (a later repeat of a key wins), checked by building
    the :class:`OperatorConfig` they make. Raises ValueError saying what is wrong and listing the
    valid keys."""
    out: dict[str, OperatorValue] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise ValueError(
                f"--operator expects KEY=VALUE, got {item!r}; valid keys: {_valid_keys()}"
            )
        out[key] = parse_value(key, text)
    operator_config(out)
    return out


def operator_config(overrides: Mapping[str, OperatorValue] | None = None) -> OperatorConfig:
    """The default :class:`OperatorConfig` with ``overrides`` applied (lists become tuples).

    Raises ValueError for an unknown key (listing the valid ones) or a value the config refuses.
    """
    overrides = dict(overrides or {})
    defaults = operator_defaults()
    unknown = [k for k in overrides if k not in defaults]
    if unknown:
        raise ValueError(f"unknown operator key {unknown[0]!r}; valid keys: {_valid_keys()}")
    fixed = {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in overrides.items()}
    for k, v in fixed.items():
        if isinstance(defaults[k], tuple) != isinstance(v, tuple):
            kind = "a list of numbers" if isinstance(defaults[k], tuple) else "one number"
            raise ValueError(f"operator {k} must be {kind}, got {v!r}")
    try:
        return dataclasses.replace(OperatorConfig(), **fixed)
    except (TypeError, ValueError) as e:
        raise ValueError(f"operator override refused: {e}") from None

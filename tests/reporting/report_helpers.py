"""Synthetic ``evaluate --out`` results for the report tests (no simulation)."""

from __future__ import annotations

SEEDS = [1000, 1001, 1002, 1003]


def _episode(seed: int, tracking: float, success: float) -> dict:
    return {
        "seed": seed,
        "tracking_error_cm": tracking,
        "tracking_error_p95_cm": 2 * tracking,
        "smoothness_rad_s2": 3.0 + 0.01 * seed % 7,
        "torque_nm": 1.0 + tracking / 10,
        "success": success,
        "duration_s": 10.0,
    }


def result(label: str, spec: str, offset: float, forces=(0.0, 30.0)) -> dict:
    """An ``evaluate --out`` result: tracking = base + offset + force/10, success unless the
    force is 30 N and the seed odd (ik) / never failing (others)."""
    cells = []
    for task in ("pick_place", "door"):
        for f in forces:
            eps = [
                _episode(
                    s,
                    1.0 + (s - 1000) * 0.1 + offset + f / 10,
                    0.0 if (f > 0 and s % 2 and label == "ik") else 1.0,
                )
                for s in SEEDS
            ]
            cells.append(
                {
                    "controller": spec,
                    "label": label,
                    "task": task,
                    "force_n": f,
                    "episodes": len(SEEDS),
                    "seeds": SEEDS,
                    "per_episode": eps,
                    "wall_s": 2.5,
                }
            )
    return {
        "config": {"controllers": [spec if label == spec else f"{label}={spec}"], "operator": {}},
        "machine": {"platform": "Linux-x86_64", "cpu_usable": 2, "python": "3.12", "mujoco": "4"},
        "created": "2026-01-01T00:00:00+00:00",
        "wall_s": 10.0,
        "cells": cells,
    }

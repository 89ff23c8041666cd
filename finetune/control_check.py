"""Check that an actor-lr-0 control run left the policy's mean where it started.

An lr-0 control (``finetune-ppo --actor-lr 0``) collects the same episodes as its PPO run with
the actor frozen: its checkpoint must hold the start policy's weights, every tensor equal bit
for bit, except ``log_std`` (the exploration std, which the deterministic evaluation never
reads). When that holds, the start policy's held-out evaluation is the control's.

    python -m finetune.control_check START_FOLDER CONTROL_FOLDER

Exit status 0 when they agree, 1 (naming the tensors that differ) when they do not.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from teleop_data.fileio import FileProblem, check_safetensors

WEIGHTS = "model.safetensors"
EXEMPT: frozenset[str] = frozenset({"log_std"})
"""Tensors a control may change: the learned exploration std."""


def _load(folder: Path) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file

    path = Path(folder) / WEIGHTS
    check_safetensors(path, "pass a complete pretrained_model folder")  # missing, truncated…
    return load_file(str(path))


def differing_tensors(start: Path, control: Path) -> list[str]:
    """Names of the tensors (other than :data:`EXEMPT`) that differ between the two folders'
    weights, or are in one of them only; empty when the mean is unchanged."""
    a, b = _load(start), _load(control)
    names = sorted(set(a) | set(b))
    out = []
    for n in names:
        if n.split(".")[-1] in EXEMPT:
            continue
        if n not in a or n not in b:
            out.append(f"{n} (only in {'the start' if n in a else 'the control'})")
        elif a[n].shape != b[n].shape or not np.array_equal(a[n], b[n]):
            out.append(n)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m finetune.control_check", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("start", type=Path, help="the policy folder the runs started from")
    p.add_argument("control", type=Path, help="the lr-0 control's pretrained_model folder")
    args = p.parse_args(argv)
    try:
        bad = differing_tensors(args.start, args.control)
    except FileProblem as e:
        print(f"control_check: {e}", file=sys.stderr)
        return 2
    if bad:
        print(
            f"control_check: the control's mean differs from {args.start} in {len(bad)} "
            f"tensor(s): {', '.join(bad[:8])}{' …' if len(bad) > 8 else ''}",
            file=sys.stderr,
        )
        return 1
    print(f"control_check: {args.control} holds the weights of {args.start} (log_std aside)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

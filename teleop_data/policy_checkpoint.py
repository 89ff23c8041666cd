"""Checking and loading a LeRobot policy checkpoint for ``policy:PATH``, before any episode.

Each step fails with one :class:`PolicyLoadError` line that names the file and says what is
wrong, so ``record-session`` and ``evaluate`` refuse a checkpoint before they record or run
anything (docs/design.md § Checkpoint checks):

1. :func:`read_config`: ``config.json`` is JSON, names a registered policy type, and parses.
2. :func:`check_features`: the policy reads only what a controller gives (``observation.vr``
   (14), ``observation.state`` (28), ``observation.task`` (6), the contract's shapes) and
   writes ``action`` (28). An ACT or diffusion checkpoint trained on a converted dataset reads
   ``observation.environment_state`` (or images) and is refused here.
3. :func:`load_policy`: the weights load strictly (shapes, truncated files) and are finite.
4. :func:`load_processors`: the processors load and their normalisation statistics are finite.
5. :func:`probe`: one neutral frame through preprocessor → ``select_action`` → postprocessor
   gives a finite action (this also builds the int8 path, see :func:`choose_inference_dtype`).

Everything heavy (torch, LeRobot) is imported inside the functions.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from teleop_data.contract import (
    ACTION,
    ACTION_DIM,
    FEATURE_DIMS,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    POLICY_INPUTS,
    TASKS,
)

log = logging.getLogger(__name__)

INT8_CAPABLE_DEVICES: tuple[str, ...] = ("cpu",)
"""Devices on which ``policy:PATH`` (no suffix) rolls out with ``inference_dtype="int8"``."""

_said_fp32_fallback = False  # the int8 → float32 fallback is logged once per process


class PolicyLoadError(OSError):
    """A ``policy:PATH`` that cannot drive the arms: an unreadable, corrupt or incompatible
    checkpoint file (like :class:`gzip.BadGzipFile`, an OSError: the CLIs report it in one line
    and exit 1), or an inference path this machine cannot build."""


def one_line(e: BaseException, limit: int = 300) -> str:
    """``e`` as ``Type: message`` on one line, at most ``limit`` characters."""
    text = " ".join(str(e).split()) or "(no message)"
    if len(text) > limit:
        text = text[: limit - 1] + "…"
    return f"{type(e).__name__}: {text}"


def _contract_inputs() -> str:
    return ", ".join(f"{k} ({FEATURE_DIMS[k]})" for k in POLICY_INPUTS)


# ---------------------------------------------------------------- 1. config.json
def read_config(folder: Path, label: str) -> Any:
    """The checkpoint's ``PreTrainedConfig`` (LeRobot's own types and the installed plugins
    registered first).

    ``label`` (e.g. ``policy:PATH``) starts every error message."""
    import lerobot.policies  # noqa: F401  (registers LeRobot's own policy types: act, diffusion…)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # imports installed lerobot_policy_* plugins
    path = folder / "config.json"
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise PolicyLoadError(
            f"{label}: {path} is not valid JSON ({e.msg}, line {e.lineno}): the file is "
            "truncated or is not a LeRobot config; use a complete pretrained_model folder"
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise PolicyLoadError(f"{label}: cannot read {path} ({one_line(e)})") from None
    kind = raw.get("type") if isinstance(raw, dict) else None
    known = sorted(PreTrainedConfig.get_known_choices())
    if not isinstance(kind, str):
        raise PolicyLoadError(f"{label}: {path} names no policy 'type' (a LeRobot config has one)")
    if kind not in known:
        raise PolicyLoadError(
            f"{label}: unknown policy type {kind!r} in {path}; registered types: "
            f"{', '.join(known)} (a plugin's type needs its package installed, e.g. "
            "lerobot_policy_teleop_lstm for teleop_lstm)"
        )
    try:
        return PreTrainedConfig.from_pretrained(folder)
    except Exception as e:  # draccus, the config's own validation: any of them is one line
        raise PolicyLoadError(
            f"{label}: {path} is not a valid {kind} config ({one_line(e)})"
        ) from None


# ---------------------------------------------------------------- 2. features
def check_features(config: Any, label: str) -> None:
    """The config's input and output features against the contract (see the module docs)."""
    kind = config.type
    inputs = dict(config.input_features or {})
    outputs = dict(config.output_features or {})
    extra = [k for k in inputs if k not in POLICY_INPUTS]
    if extra:
        raise PolicyLoadError(
            f"{label}: the {kind} policy reads {', '.join(extra)}, not an input of a policy "
            f"controller (it gives {_contract_inputs()}); train a policy on those features "
            "(teleop_lstm does) to roll it out here"
        )
    if not inputs:
        raise PolicyLoadError(f"{label}: the {kind} config lists no input features")
    for k, ft in inputs.items():
        if tuple(ft.shape) != (FEATURE_DIMS[k],):
            raise PolicyLoadError(
                f"{label}: the {kind} policy reads {k} of shape {tuple(ft.shape)}; the contract's "
                f"{k} has shape ({FEATURE_DIMS[k]},)"
            )
    if ACTION not in outputs:
        raise PolicyLoadError(
            f"{label}: the {kind} policy writes no {ACTION!r} (outputs: "
            f"{', '.join(outputs) or 'none'}); a controller needs {ACTION} ({ACTION_DIM})"
        )
    if tuple(outputs[ACTION].shape) != (ACTION_DIM,):
        raise PolicyLoadError(
            f"{label}: the {kind} policy writes an action of shape "
            f"{tuple(outputs[ACTION].shape)}; the contract's action has shape ({ACTION_DIM},) "
            "(14 joint targets, 14 feed-forward torques)"
        )


# ---------------------------------------------------------------- 3. weights
def _quietly(fn, *args, **kwargs):
    """``fn(...)`` with its stdout (LeRobot prints "Loading weights from local directory")
    sent to this module's debug log: stdout is for a command's results."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        out = fn(*args, **kwargs)
    for line in buf.getvalue().splitlines():
        log.debug("%s", line)
    return out


def non_finite(named: Any) -> list[str]:
    """Names of the floating-point tensors/arrays in ``named`` ((name, value) pairs) that hold a
    NaN or an infinity."""
    import torch

    bad = []
    for name, v in named:
        if isinstance(v, torch.Tensor):
            if v.is_floating_point() and not bool(torch.isfinite(v).all()):
                bad.append(name)
        elif v is not None:
            a = np.asarray(v)
            if a.dtype.kind == "f" and not np.isfinite(a).all():
                bad.append(name)
    return bad


def load_policy(folder: Path, config: Any, label: str) -> Any:
    """The policy with strictly loaded, finite weights (in eval mode)."""
    from lerobot.policies.factory import get_policy_class

    weights = folder / "model.safetensors"
    try:
        cls = get_policy_class(config.type)
        policy = _quietly(cls.from_pretrained, folder, config=config, strict=True)
    except Exception as e:  # size mismatch, missing keys, truncated file, a missing extra
        raise PolicyLoadError(
            f"{label}: cannot load {weights} into a {config.type} policy ({one_line(e)})"
        ) from None
    bad = non_finite([*policy.named_parameters(), *policy.named_buffers()])
    if bad:
        raise PolicyLoadError(
            f"{label}: {weights} holds non-finite values (NaN or inf) in {len(bad)} tensor(s): "
            f"{', '.join(bad[:4])}{', …' if len(bad) > 4 else ''}; the training run diverged or "
            "the file is damaged: use an earlier checkpoint"
        )
    policy.eval()
    return policy


# ---------------------------------------------------------------- 4. processors
def load_processors(folder: Path, config: Any, device: str, label: str) -> tuple[Any, Any]:
    """(preprocessor, postprocessor) of the checkpoint, with finite normalisation statistics."""
    from lerobot.policies.factory import make_pre_post_processors

    try:
        pre, post = make_pre_post_processors(
            config,
            pretrained_path=str(folder),
            preprocessor_overrides={"device_processor": {"device": device}},
        )
    except Exception as e:
        raise PolicyLoadError(
            f"{label}: cannot load the processors (policy_preprocessor.json, "
            f"policy_postprocessor.json and their .safetensors) from {folder} ({one_line(e)})"
        ) from None
    for which, pipeline in (("preprocessor", pre), ("postprocessor", post)):
        for step in pipeline.steps:
            stats = {}
            for attr in ("stats", "_tensor_stats"):
                for key, per in (getattr(step, attr, None) or {}).items():
                    stats.update({f"{key}.{s}": v for s, v in (per or {}).items()})
            bad = non_finite(stats.items())
            if bad:
                raise PolicyLoadError(
                    f"{label}: the {which}'s normalisation statistics {', '.join(sorted(bad))} "
                    "are not finite (NaN or inf): recompute the dataset statistics and retrain, "
                    "or use a checkpoint with finite ones"
                )
    return pre, post


# ---------------------------------------------------------------- 5. inference dtype and probe
def neutral_batch() -> dict[str, Any]:
    """One plausible frame (1, D) float32: both hands at the torso origin with identity
    orientation (targets and measured palms alike), joints at zero and at rest, the first task,
    grippers open, not engaged."""
    import torch

    vr = np.tile([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], 2)
    task = np.zeros(FEATURE_DIMS[OBS_TASK])
    task[0] = 1.0  # TASKS[0]
    assert len(TASKS) + 3 == task.shape[0]
    state = np.zeros(FEATURE_DIMS[OBS_STATE])
    return {
        k: torch.from_numpy(v.astype(np.float32)[None])
        for k, v in (
            (OBS_VR, vr),
            (OBS_STATE, state),
            (OBS_TASK, task),
            (OBS_HAND, vr),
            (OBS_EFFORT, np.zeros(FEATURE_DIMS[OBS_EFFORT])),
            (OBS_DISTURBANCE, np.zeros(FEATURE_DIMS[OBS_DISTURBANCE])),
            (OBS_IK, np.zeros(FEATURE_DIMS[OBS_IK])),
        )
    }


def probe(policy: Any, pre: Any, post: Any, label: str) -> None:
    """One neutral frame end to end; the action must be finite (28,). Resets the policy."""
    import torch

    with torch.inference_mode():
        action = post(policy.select_action(pre(neutral_batch())))
    policy.reset()
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,) or not np.isfinite(a).all():
        raise PolicyLoadError(
            f"{label}: a neutral frame gives a non-finite or misshapen action (shape "
            f"{tuple(np.shape(action))}, finite: {bool(np.isfinite(a).all())}); the checkpoint "
            "cannot drive the arms"
        )


def choose_inference_dtype(config: Any, requested: str | None, device: str) -> bool:
    """Set ``config.inference_dtype`` for a rollout; True when it is the automatic int8 choice
    (to be confirmed by :func:`settle_inference_dtype`).

    ``requested`` (a ``policy:PATH@DTYPE`` suffix) wins; with none, a policy that has the option
    rolls out in int8 on :data:`INT8_CAPABLE_DEVICES` (the quantised fast path: training,
    checkpoints and ``@float32`` stay fp32) and keeps its saved value elsewhere, or where its
    config says int8 cannot run (``int8_capable`` false: teleop_lstm's ``core="mlp"``)."""
    if not hasattr(config, "inference_dtype"):
        if requested is not None:
            raise PolicyLoadError(
                f"a {config.type} policy has no inference_dtype option; drop the @{requested} "
                "suffix"
            )
        return False
    auto = (
        requested is None
        and device in INT8_CAPABLE_DEVICES
        and getattr(config, "int8_capable", True)
    )
    dtype = "int8" if auto else requested
    if dtype is not None:
        config.inference_dtype = dtype
        config.__post_init__()  # validates the value (and says which are valid)
    return auto


def settle_inference_dtype(policy: Any, pre: Any, post: Any, auto: bool, label: str) -> None:
    """Probe the policy; an automatic int8 choice that cannot run here (no C compiler, a failed
    build) falls back to float32, said once per process in the log."""
    global _said_fp32_fallback
    try:
        probe(policy, pre, post, label)
        return
    except PolicyLoadError:
        raise
    except Exception as e:
        if not auto:
            raise PolicyLoadError(f"{label}: the first action failed ({one_line(e)})") from None
        reason = one_line(e, limit=200)
    policy.config.inference_dtype = "float32"
    policy.reset()
    if not _said_fp32_fallback:
        _said_fp32_fallback = True
        log.warning(
            "%s: rolling out in float32: the int8 fast path cannot run here (%s); set $CC to a "
            "C compiler for it, or pass @float32 to choose float32",
            label,
            reason,
        )
    try:
        probe(policy, pre, post, label)
    except PolicyLoadError:
        raise
    except Exception as e:
        raise PolicyLoadError(f"{label}: the first action failed ({one_line(e)})") from None

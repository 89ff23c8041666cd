"""Controllers that turn an observation into a joint command: IK+PD, IK+PD with gravity
compensation, IK+PD with gravity compensation and a disturbance observer, and the hook for a
learned policy checkpoint.

Every controller returns ``(q_target (14,), tau_ff (14,))``; the loop passes it through the safety
layer before the motor PD.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np

from teleop_data import policy_checkpoint as ck
from teleop_data.contract import (
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    Observation,
    split_action,
    unpack_vr,
)
from teleop_data.dob import DisturbanceFeature, DOBConfig, MomentumObserver, compensation
from teleop_data.ik import ArmIK, IKConfig
from teleop_data.robot import GRIPPER_OPEN_M, RobotIndex, build_robot_spec

CLASSICAL_CONTROLLERS: tuple[str, ...] = ("ik", "ik_gravity", "ik_dob")
"""The controllers built from the robot model alone (no checkpoint)."""
CONTROLLERS: tuple[str, ...] = (*CLASSICAL_CONTROLLERS, "policy:PATH[@int8]")
POLICY_DTYPES: tuple[str, ...] = ("float32", "int8")
"""Suffixes of ``policy:PATH@DTYPE``: the policy's ``inference_dtype`` for this run. Without
one, a policy that has the option rolls out in int8 on CPU (float32 where int8 cannot be built)."""


def split_policy_spec(spec: str) -> tuple[str, str | None]:
    """``policy:PATH[@DTYPE]`` → (PATH, DTYPE or None).

    The text after the last ``@`` is a suffix unless it holds a ``/`` or ``PATH@TEXT`` is an
    existing folder (a path with an ``@`` in it). Raises ValueError for an empty path or an
    unknown suffix, naming the valid ones."""
    path = spec.removeprefix("policy:")
    dtype = None
    head, sep, tail = path.rpartition("@")
    valid = ", ".join(f"@{d}" for d in POLICY_DTYPES)
    if sep and "/" not in tail and not Path(path).expanduser().is_dir():
        if tail not in POLICY_DTYPES:
            raise ValueError(
                f"policy:{path}: unknown suffix @{tail}; valid suffixes: {valid} (none: int8 on "
                "CPU when a C compiler is present, else float32)"
            )
        path, dtype = head, tail
    if not path:
        raise ValueError(
            f"policy controller needs a path: policy:PATH/TO/pretrained_model (optionally {valid})"
        )
    return path, dtype


class Controller(Protocol):
    """A per-tick controller. ``active`` (2,) says which arms follow their targets this tick
    (clutch engaged and input accepted); an inactive arm must hold its joints."""

    name: str

    def reset(self, q: np.ndarray) -> None: ...

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def sync(self, q_command: np.ndarray) -> None:
        """Told the command that actually went to the motors (after the safety layer)."""
        ...


class TorqueObserving(Protocol):
    """Optional extra of a controller: the loop calls ``observe_torque`` after every tick's
    physics, when the controller has it (``getattr``), with the mean motor torque (14,) N·m the
    PD actually applied during that tick (after the torque limits' clipping) — what a real
    joint's current sensing reports. The disturbance observer of ``ik_dob`` needs it."""

    def observe_torque(self, tau: np.ndarray) -> None: ...


class GravityModel:
    """Gravity torques of the nominal robot (grippers included, payload unknown)."""

    def __init__(self) -> None:
        self.model = build_robot_spec(visual=False).compile()
        self.data = mujoco.MjData(self.model)
        self.index = RobotIndex.from_model(self.model)
        self.data.qpos[self.index.finger_qpos.ravel()] = GRIPPER_OPEN_M
        self._out = np.zeros(self.model.nv)

    def torques(self, q: np.ndarray) -> np.ndarray:
        """g(q) (14,) N·m for arm joint positions ``q`` (14,) rad, at zero velocity."""
        m, d = self.model, self.data
        d.qpos[self.index.qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_rne(m, d, 0, self._out)
        return self._out[self.index.dof].copy()


class IKController:
    """IK (mink) to joint targets; τ_ff = 0 (the paper's baseline) or gravity compensation."""

    def __init__(self, gravity_compensation: bool = False, ik: IKConfig | None = None) -> None:
        self.name = "ik_gravity" if gravity_compensation else "ik"
        self.ik = ArmIK(ik)
        self.gravity = GravityModel() if gravity_compensation else None

    def reset(self, q: np.ndarray) -> None:
        self.ik.reset(q)

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, quat = unpack_vr(obs.vr)
        q_target = self.ik.solve(pos, quat, active=active)
        if self.gravity is None:
            tau = np.zeros(14)
        else:
            tau = self.gravity.torques(obs.state[:14])
        return q_target, tau

    def sync(self, q_command: np.ndarray) -> None:
        self.ik.follow(q_command)


class DOBController(IKController):
    """IK + joint PD + gravity compensation + a disturbance observer (``ik_dob``).

    τ_ff = clip(g(q) − gain · τ̂_ext, ±τ_lim), where τ̂_ext is the low-passed generalised-momentum
    observer estimate of the external joint torque (:mod:`teleop_data.dob`), from the measured
    q, q̇ (``observation.state``) and the motor torque applied in the previous tick (told through
    :meth:`observe_torque`). The observer runs on both arms whether they are engaged or holding.
    """

    def __init__(self, dob: DOBConfig | None = None, ik: IKConfig | None = None) -> None:
        super().__init__(False, ik)
        self.name = "ik_dob"
        self.observer = MomentumObserver(dob)
        self._tau_applied: np.ndarray | None = None
        self._ticks = 0
        self._warned = False

    def reset(self, q: np.ndarray) -> None:
        super().reset(q)
        self.observer.reset()
        self._tau_applied = None
        self._ticks = 0

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, quat = unpack_vr(obs.vr)
        q_target = self.ik.solve(pos, quat, active=active)
        q, qd = obs.state[:14], obs.state[14:]
        if self._ticks > 0 and self._tau_applied is None and not self._warned:
            self._warned = True
            logging.getLogger(__name__).warning(
                "ik_dob was not told the applied torque (observe_torque) after a tick: its "
                "observer stands still and it acts as ik_gravity; a wrapper around the "
                "controller must pass observe_torque on"
            )
        estimate = self.observer.update(q, qd, self._tau_applied)
        self._tau_applied = None
        self._ticks += 1
        g = self.observer.dynamics.gravity(q)
        return q_target, compensation(g, estimate, self.observer.config.gain)

    def observe_torque(self, tau: np.ndarray) -> None:
        self._tau_applied = np.array(tau, dtype=float)


def make_controller(spec: str) -> Controller:
    """``ik``, ``ik_gravity``, ``ik_dob`` or ``policy:PATH`` (a LeRobot ``pretrained_model``
    folder; ``policy:PATH@int8`` / ``@float32`` sets the policy's ``inference_dtype`` for this
    run).

    Raises ValueError naming the valid choices for anything else.
    """
    if spec == "ik":
        return IKController(False)
    if spec == "ik_gravity":
        return IKController(True)
    if spec == "ik_dob":
        return DOBController()
    if spec.startswith("policy:"):
        path, dtype = split_policy_spec(spec)
        return load_policy_controller(path, inference_dtype=dtype)
    raise ValueError(f"unknown controller {spec!r}; valid: {', '.join(CONTROLLERS)}")


class PolicyController:
    """A LeRobot policy checkpoint as a controller, in place of IK+PD (same loop, same safety).

    Loaded through LeRobot's factory (its plugin discovery imports the ``teleop_lstm`` package),
    after the checks of :mod:`teleop_data.policy_checkpoint`, so that a broken or incompatible
    checkpoint fails here, in one :class:`PolicyLoadError` line, before any episode starts.
    Each tick: the observation as float32 tensors (1, D) → preprocessor (normalisation) →
    ``select_action`` (the policy carries its recurrent state) → postprocessor → (q_target (14,)
    rad, tau_ff (14,) N·m) as float64.

    An arm that is not ``active`` holds the last joint command that reached the motors (from
    :meth:`sync`), as the Controller protocol asks: the policy sees only whether *any* arm is
    engaged. The policy still runs every tick so its state follows the episode. Rollout uses one
    torch thread (``torch.set_num_threads(num_threads)``, process-wide).

    A policy that reads ``observation.effort`` gets the loop's; one that reads
    ``observation.disturbance`` or ``observation.ik`` gets them from this controller's own
    disturbance observer (:class:`~teleop_data.dob.DisturbanceFeature`) and IK (told the
    executed command in :meth:`sync`), as ``ik_dob`` computes them (docs/design.md § Policy).

    ``inference_dtype`` (``"float32"`` or ``"int8"``, as the spec ``policy:PATH@int8`` gives)
    overrides the checkpoint's ``config.inference_dtype`` for policies that have one
    (teleop_lstm). None, as a plain ``policy:PATH`` gives: int8 (the quantised fast path) on CPU,
    or float32 with one warning in the log when int8 cannot be built here (no C compiler); on
    other devices the saved value. Training and checkpoints are always float32.
    """

    PRETRAINED_FILES: tuple[str, ...] = (
        "config.json",
        "model.safetensors",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
    )
    """What a LeRobot ``pretrained_model`` folder must hold."""

    @classmethod
    def check_folder(cls, path: str | Path) -> Path:
        """``path`` as a Path if it is a LeRobot ``pretrained_model`` folder, else
        FileNotFoundError saying what was expected and where."""
        folder = Path(path).expanduser()
        hint = (
            "expected a LeRobot pretrained_model folder holding "
            f"{', '.join(cls.PRETRAINED_FILES)} (e.g. outputs/bc/checkpoints/last/pretrained_model)"
        )
        if not folder.is_dir():
            raise FileNotFoundError(f"policy:{path}: {folder.resolve()} is not a folder; {hint}")
        missing = [f for f in cls.PRETRAINED_FILES if not (folder / f).is_file()]
        if missing:
            raise FileNotFoundError(
                f"policy:{path}: {folder.resolve()} lacks {', '.join(missing)}; {hint}"
            )
        return folder

    def __init__(
        self,
        path: str | Path,
        device: str = "cpu",
        num_threads: int = 1,
        inference_dtype: str | None = None,
    ) -> None:
        folder = self.check_folder(path)
        label = f"policy:{path}"
        import torch

        torch.set_num_threads(num_threads)
        config = ck.read_config(folder, label)
        ck.check_features(config, label)
        config.device = device
        auto_int8 = ck.choose_inference_dtype(config, inference_dtype, device)
        self.policy = ck.load_policy(folder, config, label)
        self.preprocessor, self.postprocessor = ck.load_processors(folder, config, device, label)
        ck.settle_inference_dtype(
            self.policy, self.preprocessor, self.postprocessor, auto_int8, label
        )
        self.config = self.policy.config
        self.name = f"policy:{config.type}"
        self.path = folder
        self._torch = torch
        self._hold = np.zeros(14)
        reads = self.policy.config.input_features or {}
        self._reads_effort = OBS_EFFORT in reads
        # observation.disturbance: the policy's own disturbance observer, fed as ik_dob's is
        self.disturbance = DisturbanceFeature() if OBS_DISTURBANCE in reads else None
        # observation.ik: the policy's own IK, integrated from the executed command as ik's is
        self.ik = ArmIK() if OBS_IK in reads else None

    def reset(self, q: np.ndarray) -> None:
        self.policy.reset()
        self._hold = np.array(q, dtype=float)
        if self.disturbance is not None:
            self.disturbance.reset()
        if self.ik is not None:
            self.ik.reset(q)

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        torch = self._torch
        batch = {
            OBS_VR: torch.from_numpy(np.asarray(obs.vr, dtype=np.float32)[None]),
            OBS_STATE: torch.from_numpy(np.asarray(obs.state, dtype=np.float32)[None]),
            OBS_TASK: torch.from_numpy(np.asarray(obs.task, dtype=np.float32)[None]),
            OBS_HAND: torch.from_numpy(np.asarray(obs.hand, dtype=np.float32)[None]),
        }
        if self._reads_effort:
            batch[OBS_EFFORT] = torch.from_numpy(np.asarray(obs.effort, dtype=np.float32)[None])
        if self.disturbance is not None:
            est = self.disturbance.update(obs.state, obs.effort)
            batch[OBS_DISTURBANCE] = torch.from_numpy(est.astype(np.float32)[None])
        if self.ik is not None:
            q_ik = self.ik.solve(*unpack_vr(obs.vr), active=active)
            batch[OBS_IK] = torch.from_numpy(q_ik.astype(np.float32)[None])
        with torch.inference_mode():
            action = self.postprocessor(self.policy.select_action(self.preprocessor(batch)))
        q_target, tau_ff = split_action(action[0].numpy())
        for arm in (0, 1):
            if not active[arm]:
                q_target[7 * arm : 7 * arm + 7] = self._hold[7 * arm : 7 * arm + 7]
        return q_target, tau_ff

    def sync(self, q_command: np.ndarray) -> None:
        self._hold = np.array(q_command, dtype=float)
        if self.ik is not None:
            self.ik.follow(self._hold)


def load_policy_controller(path: str, inference_dtype: str | None = None) -> Controller:
    """Load a LeRobot policy checkpoint (a ``pretrained_model`` folder) as a controller, through
    LeRobot's factory, so the core never imports ``policies/``. Raises FileNotFoundError (files
    missing) or :class:`~teleop_data.policy_checkpoint.PolicyLoadError` (one line: what is wrong
    with the checkpoint)."""
    return PolicyController(path, inference_dtype=inference_dtype)

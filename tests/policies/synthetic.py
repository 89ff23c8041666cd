"""A small synthetic LeRobot v3 dataset with the contract's features, for tests and benchmarks
(a test fixture: it lives here, not in the plugin's wheel).

Not a simulation: smooth VR hand targets drive a fixed linear "pseudo-IK" map to joint targets,
the joints follow their targets as a first-order lag, and the feed-forward torques are a fixed
smooth function of the joint positions plus a task-dependent offset. The actions are therefore a
smooth, learnable function of the VR targets, the state and the task context, so a short BC run
visibly lowers the loss. Built offline with ``LeRobotDataset.create``/``add_frame``/
``save_episode``/``finalize``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from teleop_data.contract import (
    ACTION,
    DYNAMICS_DIM,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_ENV,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    TASKS,
    lerobot_features,
)

FPS = 50
DT = 1.0 / FPS
_HOME_Q = np.array([0.3, 0.12, 0.0, -0.2, 0.0, 0.2, 0.0, 0.3, -0.12, 0.0, -0.2, 0.0, 0.2, 0.0])
_HOME_P = np.array([[0.28, 0.2, 0.1], [0.28, -0.2, 0.1]])


def contract_dataset_features() -> dict[str, dict]:
    """LeRobot feature specs (float32, shapes and per-dimension names) of the contract."""
    return lerobot_features()


def _axis_angle_quat(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (…, 3) → unit quaternions wxyz (…, 4)."""
    ang = np.linalg.norm(r, axis=-1, keepdims=True)
    axis = r / np.maximum(ang, 1e-12)
    return np.concatenate([np.cos(ang / 2), np.sin(ang / 2) * axis], axis=-1)


def synthetic_episode(rng: np.random.Generator, n: int, task: str) -> dict[str, np.ndarray]:
    """One episode of ``n`` frames: arrays (n, D) float32 per contract feature."""
    mix = np.random.default_rng(12345)  # the same "robot" for every episode and dataset
    ik = mix.normal(0.0, 1.0, (14, 12)) * np.r_[np.full(6, 2.0), np.full(6, 0.4)]
    grav = mix.normal(0.0, 1.5, (14, 14))
    task_offset = mix.normal(0.0, 1.0, (len(TASKS), 14))
    t = np.arange(n) * DT
    freq = rng.uniform(0.2, 0.8, (2, 2, 3))
    amp = rng.uniform(0.03, 0.08, (2, 2, 3))
    phase = rng.uniform(0, 2 * np.pi, (2, 2, 3))
    wave = (amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None, None] + phase[None])).sum(
        1
    )  # (n, 2, 3)
    pos = _HOME_P[None] + wave
    rfreq = rng.uniform(0.1, 0.5, (2, 3))
    rvec = 0.4 * np.sin(2 * np.pi * rfreq[None] * t[:, None, None] + rng.uniform(0, 6, (2, 3)))
    quat = _axis_angle_quat(rvec)  # (n, 2, 4)
    grippers = 0.5 + 0.5 * np.sin(2 * np.pi * rng.uniform(0.1, 0.3, 2)[None] * t[:, None])
    engaged = (t >= 0.2).astype(float)
    k = TASKS.index(task)
    q_des = _HOME_Q + np.concatenate([(pos - _HOME_P).reshape(n, 6), rvec.reshape(n, 6)], 1) @ ik.T
    q = np.empty((n, 14))
    qd = np.empty((n, 14))
    a_q = np.empty((n, 14))
    q_now = q_des[0].copy()
    q_prev = q_now.copy()
    for i in range(n):
        q[i], qd[i] = q_now, (q_now - q_prev) / DT
        a_q[i] = q_des[i] + 0.5 * (q_des[i] - q_now)
        q_prev, q_now = q_now, q_now + 0.3 * (a_q[i] - q_now)
    tau = np.sin(q) @ grav.T * 0.3 + 0.5 * task_offset[k]
    vr = np.concatenate([pos, quat], -1).reshape(n, 14)
    env = np.zeros((n, 16))
    if task == "door":
        env[:, 14] = 0.5 * (1 - np.cos(np.pi * t / t[-1]))
        env[:, 15] = np.gradient(env[:, 14], DT)
    out = {
        OBS_VR: vr,
        OBS_STATE: np.concatenate([q, qd], 1),
        OBS_TASK: np.concatenate(
            [np.tile(np.eye(len(TASKS))[k], (n, 1)), grippers, engaged[:, None]], 1
        ),
        # The "measured palm": the target one frame late (the joints lag their targets).
        OBS_HAND: np.concatenate([vr[:1], vr[:-1]]),
        # The "applied torque" of the tick before: the commanded torque one frame late.
        OBS_EFFORT: np.concatenate([np.zeros((1, 14)), tau[:-1]]),
        OBS_DISTURBANCE: 0.5 * np.concatenate([np.zeros((1, 14)), tau[:-1]]) - 0.2 * tau,
        OBS_IK: q_des,  # the "IK solution": the targets the joints are driven towards
        OBS_ENV: env,
        ACTION: np.concatenate([a_q, tau], 1),
        PRIV_WRENCH: rng.normal(0.0, 1.0, (n, 12)),
        PRIV_HAND_POSE: vr + rng.normal(0.0, 0.002, vr.shape),
        PRIV_DYNAMICS: np.tile(rng.uniform(0.5, 1.5, DYNAMICS_DIM), (n, 1)),
    }
    return {key: v.astype(np.float32) for key, v in out.items()}


def make_synthetic_dataset(
    root: str | Path,
    repo_id: str = "local/synthetic_g1_teleop",
    episodes: int = 6,
    frames: int = 150,
    seed: int = 0,
):
    """Create (and finalize) a synthetic dataset at ``root`` (must not exist); returns the
    ``LeRobotDataset``. Tasks cycle through :data:`TASKS`; lengths vary ±20 % around ``frames``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=FPS,
        features=contract_dataset_features(),
        root=root,
        robot_type="unitree_g1_arms",
        use_videos=False,
    )
    for e in range(episodes):
        task = TASKS[e % len(TASKS)]
        n = int(frames * rng.uniform(0.8, 1.2))
        ep = synthetic_episode(rng, n, task)
        for i in range(n):
            ds.add_frame({**{k: v[i] for k, v in ep.items()}, "task": task})
        ds.save_episode()
    ds.finalize()
    return ds

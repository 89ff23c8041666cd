"""Recurrent rollout storage: one iteration's transitions, split into sequences for the update.

A rollout is T ticks of N slots (time-major arrays (T, N, ·), :class:`Trajectories`). For the
recurrent actor it is cut into **segments**: a segment starts at every episode start and at
every ``sequence_length``-th tick (``t % L == 0``, which bounds the length and is where the
rollout recorded the actor's carry), and runs to the next start. Segments are right-padded to a
common length into :class:`SequenceBatch` tensors (S, L, ·) with a ``valid`` mask, and each
gets the actor's carry at its first tick: the episode-start carry for episodes that begin there,
else the carry the rollout recorded at that tick. One ``sequence_mean`` call per minibatch then
recomputes the means of all its segments.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import Tensor

from finetune.actor_critic import arm_mask, carry_from_numpy, start_carry


@dataclass
class Trajectories:
    """One rollout, time-major (T ticks, N slots). Normalised actor inputs and actions."""

    vr: np.ndarray  # (T, N, 14) observation.vr (m, unit quaternions)
    state: np.ndarray  # (T, N, 28) observation.state, normalised
    task: np.ndarray  # (T, N, C) the actor's context input (observation.task [+ hand error])
    prev_action: np.ndarray  # (T, N, 28) previous mean the actor saw (0 at an episode start)
    action: np.ndarray  # (T, N, 28) applied action, normalised (mean on released arms)
    mean: np.ndarray  # (T, N, 28) actor mean at collection
    log_prob: np.ndarray  # (T, N) log-probability of action over the engaged dims
    active: np.ndarray  # (T, N, 2) bool: arms engaged when acting
    bc_mean: np.ndarray  # (T, N, 28) frozen BC mean on the same inputs
    reward: np.ndarray  # (T, N) total reward
    terminated: np.ndarray  # (T, N) bool: the operator ended the episode (no bootstrap)
    truncated: np.ndarray  # (T, N) bool: time limit (bootstrap from the final observation)
    episode_start: np.ndarray  # (T, N) bool: tick t is the first of an episode
    critic_obs: np.ndarray  # (T, N, 100) critic input at tick t
    final_critic_obs: np.ndarray  # (T, N, 100) critic input of the final obs (valid if truncated)
    last_critic_obs: np.ndarray  # (N, 100) critic input after the last tick
    carries: dict[str, np.ndarray]  # actor carry at t = 0, L, 2L, … : each (C, …) per field
    reward_terms: dict[str, np.ndarray]  # raw term values (T, N) per name
    episodes: list[dict[str, Any]]  # per ended episode: task, length, return, success, …
    levels: np.ndarray  # (N,) curriculum levels after the rollout
    sequence_length: int = 32

    @property
    def shape(self) -> tuple[int, int]:
        return self.reward.shape

    @staticmethod
    def concat_envs(parts: list[Trajectories]) -> Trajectories:
        """Join the slots of several workers' rollouts (same T) along N."""
        if len(parts) == 1:
            return parts[0]
        kw: dict[str, Any] = {}
        for f in fields(Trajectories):
            vals = [getattr(p, f.name) for p in parts]
            if f.name == "carries":
                kw[f.name] = {
                    k: np.concatenate([v[k] for v in vals], axis=2 if k in ("h", "c") else 1)
                    for k in vals[0]
                }
            elif f.name == "reward_terms":
                kw[f.name] = {k: np.concatenate([v[k] for v in vals], 1) for k in vals[0]}
            elif f.name == "episodes":
                kw[f.name] = [e for v in vals for e in v]
            elif f.name == "sequence_length":
                kw[f.name] = vals[0]
            elif f.name in ("last_critic_obs", "levels"):
                kw[f.name] = np.concatenate(vals, 0)
            else:
                kw[f.name] = np.concatenate(vals, 1)
        return Trajectories(**kw)


@dataclass
class Segments:
    """Where the segments are: slot, first tick and length of each (S,)."""

    env: np.ndarray
    start: np.ndarray
    length: np.ndarray

    @property
    def max_length(self) -> int:
        return int(self.length.max())


def split_segments(episode_start: np.ndarray, sequence_length: int) -> Segments:
    """Segments of a (T, N) rollout: a new one at every episode start and every
    ``sequence_length``-th tick; ordered by slot, then time."""
    t_len, n = episode_start.shape
    cut = episode_start.copy()
    cut[::sequence_length] = True
    env, start, length = [], [], []
    for k in range(n):
        starts = np.flatnonzero(cut[:, k])
        ends = np.r_[starts[1:], t_len]
        env.append(np.full(len(starts), k))
        start.append(starts)
        length.append(ends - starts)
    return Segments(np.concatenate(env), np.concatenate(start), np.concatenate(length))


def pad_index(seg: Segments) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time index (S, L), slot index (S, L), valid (S, L)) gathering padded segments from
    (T, N, ·) arrays; padded positions repeat the segment's last tick and are not valid."""
    ar = np.arange(seg.max_length)
    valid = ar[None] < seg.length[:, None]
    t_idx = seg.start[:, None] + np.minimum(ar[None], seg.length[:, None] - 1)
    e_idx = np.broadcast_to(seg.env[:, None], t_idx.shape)
    return t_idx, e_idx, valid


def pad(x: np.ndarray | Tensor, seg: Segments) -> np.ndarray | Tensor:
    """A (T, N, …) array → padded segments (S, L, …)."""
    t_idx, e_idx, _ = pad_index(seg)
    return x[t_idx, e_idx]


def unpad(x: np.ndarray, seg: Segments, t_len: int, n: int) -> np.ndarray:
    """Padded segments (S, L, …) → the (T, N, …) array (the inverse of :func:`pad` on the
    valid positions)."""
    t_idx, e_idx, valid = pad_index(seg)
    out = np.zeros((t_len, n, *x.shape[2:]), dtype=x.dtype)
    out[t_idx[valid], e_idx[valid]] = x[valid]
    return out


@dataclass
class SequenceBatch:
    """Padded sequences (S, L, ·) of a rollout (or a minibatch of them), torch tensors."""

    vr: Tensor
    state: Tensor
    task: Tensor
    prev_action: Tensor
    action: Tensor
    old_mean: Tensor
    old_log_prob: Tensor  # (S, L)
    mask: Tensor  # (S, L, 28) float: engaged dims
    bc_mean: Tensor
    advantages: Tensor  # (S, L)
    returns: Tensor  # (S, L)
    old_values: Tensor  # (S, L)
    critic_obs: Tensor  # (S, L, 100)
    valid: Tensor  # (S, L) bool
    carry: Any  # the actor's carry at each sequence's first tick (batch S)

    def rows(self, idx: Tensor) -> SequenceBatch:
        """The sub-batch of sequences ``idx``."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "carry":
                kw[f.name] = type(v)(
                    v.hist[idx], v.vr_prev[idx], v.h[:, idx], v.c[:, idx], v.last_action[idx]
                )
            else:
                kw[f.name] = v[idx]
        return SequenceBatch(**kw)


def build_sequences(
    traj: Trajectories, policy: Any, advantages: np.ndarray, returns: np.ndarray, values: np.ndarray
) -> SequenceBatch:
    """All segments of ``traj`` as one padded :class:`SequenceBatch` with their start carries.

    ``advantages``, ``returns``, ``values``: (T, N) from GAE.
    """
    seg = split_segments(traj.episode_start, traj.sequence_length)
    t_idx, e_idx, valid = pad_index(seg)

    def g(x: np.ndarray) -> Tensor:
        return torch.from_numpy(np.ascontiguousarray(x[t_idx, e_idx]))

    carry = _start_carries(traj, seg, policy)
    return SequenceBatch(
        vr=g(traj.vr),
        state=g(traj.state),
        task=g(traj.task),
        prev_action=g(traj.prev_action),
        action=g(traj.action),
        old_mean=g(traj.mean),
        old_log_prob=g(traj.log_prob.astype(np.float32)),
        mask=arm_mask(torch.from_numpy(traj.active[t_idx, e_idx])).float(),
        bc_mean=g(traj.bc_mean),
        advantages=g(advantages.astype(np.float32)),
        returns=g(returns.astype(np.float32)),
        old_values=g(values.astype(np.float32)),
        critic_obs=g(traj.critic_obs),
        valid=torch.from_numpy(valid),
        carry=carry,
    )


def _start_carries(traj: Trajectories, seg: Segments, policy: Any) -> Any:
    """The actor's carry at each segment's first tick (batch S)."""
    chunk = seg.start // traj.sequence_length
    c = traj.carries
    stored = carry_from_numpy(
        policy,
        {
            "hist": c["hist"][chunk, seg.env],
            "vr_prev": c["vr_prev"][chunk, seg.env],
            "h": np.moveaxis(c["h"][chunk, :, seg.env], 0, 1),
            "c": np.moveaxis(c["c"][chunk, :, seg.env], 0, 1),
            "last_action": c["last_action"][chunk, seg.env],
        },
    )
    is_ep = traj.episode_start[seg.start, seg.env]
    if not is_ep.any():
        return stored
    rows = np.flatnonzero(is_ep)
    fresh = start_carry(
        policy,
        torch.from_numpy(traj.vr[seg.start[rows], seg.env[rows]]),
        torch.from_numpy(traj.state[seg.start[rows], seg.env[rows]]),
    )
    from finetune.actor_critic import carry_set_rows

    return carry_set_rows(stored, rows, fresh)

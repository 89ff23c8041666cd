"""One task's scene for many episodes at once: a ``mujoco.batch.Batch``, the 250 Hz motor PD,
palm forces, latency and the per-episode model parameters.

The physics is that of :class:`teleop_data.sim.TeleopSim` stepped on the batch's thread pool:
per control tick and simulation the same PD set-up (the PD actuators' integrator state carries
the target ramp), the same palm forces ``Jᵀ F`` from the kinematics of the previous substep, the
same five ``mj_step``s; a batch is bit-identical to a loop over ``MjData``, so with nominal
parameters each row follows a ``TeleopSim`` exactly (``tests/teleop_data/test_vec_env.py``).
A tick with nothing to do between its substeps (no late command, no palm force, no τ_ff) is one
``Batch.step(nstep=5)``; the tick's mean motor torque then comes from joint-actuator-force
sensors with a five-sample history (:class:`TorqueHistory`), the substeps' own values.

Episode resets go through a scratch :class:`TeleopSim` (the very reset code of the single
environment: layout, home pose, force profiles), whose state and per-episode model fields are
then copied into the batch row; resets are rare, so that per-episode Python is off the hot path.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco.batch import Batch

from teleop_data.forces import ForceConfig, ForceProfile
from teleop_data.randomization import RandomizationConfig
from teleop_data.robot import (
    ARM_JOINTS,
    CONTROL_DT,
    GRIPPER_OPEN_M,
    HOME_Q,
    TORQUE_LIMITS,
    RobotIndex,
)
from teleop_data.safety import ArmInertia, SafetyConfig, bound_feedforward
from teleop_data.sim import TeleopSim
from teleop_data.vector.kernels import command_rows, history_mean, tick_rate

_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)
_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "mocap_pos", "mocap_quat")
_EPISODE_MODEL_FIELDS = ("body_pos", "geom_pos", "dof_frictionloss")
"""Model fields the tasks' resets write (layout, door resistance)."""
OBJECT_BODIES: dict[str, str | None] = {"pick_place": "box", "door": None, "bimanual_insert": "rod"}
"""The body whose mass ``object_mass_scale`` scales, per task (the door has no free object)."""


@dataclass
class EpisodeParams:
    """What one episode drew (nominal unless randomised); see :mod:`teleop_data.randomization`."""

    mass_scale: float = 1.0
    friction: float = 1.0
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    damping_scale: float = 1.0
    object_mass_scale: float = 1.0
    latency_substeps: int = 0
    encoder_noise_rad: float = 0.0

    @staticmethod
    def draw(cfg: RandomizationConfig, rng: np.random.Generator, substep_s: float) -> EpisodeParams:
        """Draw every parameter from its range (a degenerate range draws nothing)."""

        def u(r: tuple[float, float]) -> float:
            return r[0] if r[0] == r[1] else float(rng.uniform(r[0], r[1]))

        k_lo = int(np.ceil(cfg.latency_s[0] / substep_s - 1e-9))
        k_hi = int(np.floor(cfg.latency_s[1] / substep_s + 1e-9))
        return EpisodeParams(
            mass_scale=u(cfg.mass_scale),
            friction=u(cfg.friction),
            kp_scale=u(cfg.kp_scale),
            kd_scale=u(cfg.kd_scale),
            damping_scale=u(cfg.damping_scale),
            object_mass_scale=u(cfg.object_mass_scale),
            latency_substeps=k_lo if k_lo >= k_hi else int(rng.integers(k_lo, k_hi + 1)),
            encoder_noise_rad=u(cfg.encoder_noise_rad),
        )


def _add_contact_sensors(spec: mujoco.MjSpec, task: str) -> list[str]:
    """pick_place's success needs "no finger touches the box"; a contact sensor per finger pad
    reports it from inside the batch (contacts themselves are not bindable). Sensors do not act
    on the physics."""
    if task != "pick_place":
        return []
    names = []
    for side in ("left", "right"):
        for k in (1, 2):
            name = f"box_touch_{side}{k}"
            spec.add_sensor(
                name=name,
                type=mujoco.mjtSensor.mjSENS_CONTACT,
                objtype=mujoco.mjtObj.mjOBJ_GEOM,
                objname="box_geom",
                reftype=mujoco.mjtObj.mjOBJ_GEOM,
                refname=f"{side}_finger{k}_geom",
                intprm=[1, 0, 1],  # data: found; reduce: none; num: 1
            )
            names.append(name)
    return names


def _add_torque_sensors(spec: mujoco.MjSpec, nsample: int) -> list[str]:
    """A joint-actuator-force sensor per arm joint with a history of ``nsample`` samples: after
    a tick of ``nsample`` substeps stepped in one call, the history holds each substep's
    ``qfrc_actuator`` of the arm dofs (the sensor copies it), from which the tick's mean motor
    torque is summed in substep order as ``TeleopSim`` sums it."""
    names = []
    for joint in ARM_JOINTS:
        name = f"tau_{joint}"
        spec.add_sensor(
            name=name,
            type=mujoco.mjtSensor.mjSENS_JOINTACTFRC,
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            objname=joint,
            nsample=nsample,
        )
        names.append(name)
    return names


class TorqueHistory:
    """The (n, 14) mean arm motor torque over the last ``nsample`` substeps, N·m, read from the
    torque sensors' ring buffers in a batch's ``history`` (n, nhistory) rows.

    A sensor's buffer at ``sensor_historyadr`` is [·, cursor, ``nsample`` times, ``nsample``
    values]; the cursor is the newest sample's slot, so the oldest is the slot after it. Only
    ``mj_step`` writes the buffers (not ``mj_forward``), and a :class:`BatchScene` steps all
    its rows together, so every row and sensor has the same cursor: one gather serves all."""

    def __init__(self, model: mujoco.MjModel, sensors: list[str], history: np.ndarray) -> None:
        ids = np.array([model.sensor(name).id for name in sensors])
        ns = int(model.sensor_history[ids[0], 0])
        adr = model.sensor_historyadr[ids]
        self.nsample = ns
        self._history = history
        self._cursors = adr + 1
        values = adr[:, None] + 2 + ns + np.arange(ns)  # (14, ns): the value slots
        # Per cursor c, the value columns oldest first: (ns, 14).
        self._oldest_first = [
            np.ascontiguousarray(values[:, (c + 1 + np.arange(ns)) % ns].T, dtype=np.int64)
            for c in range(ns)
        ]

    def mean(self) -> np.ndarray:
        h = self._history
        cursor = h[:, self._cursors]
        c = int(cursor[0, 0])
        if not (cursor == c).all():
            raise RuntimeError(f"torque sensor histories out of step: cursors {cursor.tolist()}")
        return history_mean(h, self._oldest_first[c])  # summed as TeleopSim sums them


class BatchScene:
    """``n`` simulations of one task's scene.

    Args:
        task: task name.
        n: number of simulations (rows).
        nthread: threads of the batch.
        force: the palm-force settings every episode starts from.
        randomization: per-episode ranges (None: nominal).
    """

    def __init__(
        self,
        task: str,
        n: int,
        nthread: int,
        force: ForceConfig,
        randomization: RandomizationConfig | None = None,
    ) -> None:
        self.task_name = task
        self.n = n
        self.force_config = force
        self.randomization = randomization or RandomizationConfig()
        self.scratch = TeleopSim(task, force=force)
        spec = self.scratch.spec.copy()
        self._touch = _add_contact_sensors(spec, task)
        self.substeps = self.scratch.substeps
        torque_sensors = _add_torque_sensors(spec, self.substeps)
        self.model = spec.compile()
        m = self.model
        self.index = RobotIndex.from_model(m)
        self.h = float(m.opt.timestep)
        self.kp0, self.kd0 = self.scratch.kp.copy(), self.scratch.kd.copy()
        self.batch = Batch(m, n, nthread=nthread, persistent=True)
        b = self.batch
        self._state = {f: b.bind(f) for f in _STATE_FIELDS}
        self.qpos, self.qvel = self._state["qpos"], self._state["qvel"]
        self.act, self.ctrl = self._state["act"], self._state["ctrl"]
        self.qfrc_applied = b.bind("qfrc_applied")
        self._torque = TorqueHistory(m, torque_sensors, b.bind("history"))
        self.site_xpos = b.bind("site_xpos")
        self.site_xmat = b.bind("site_xmat")
        self.sensordata = b.bind("sensordata")
        self._cdof: np.ndarray | None = None  # bound once palm forces are first needed
        self._subtree_com: np.ndarray | None = None
        self._episode_fields = {f: b.expand(f) for f in _EPISODE_MODEL_FIELDS}
        self._randomized = self.randomization.active
        if self._randomized:
            self._nominal = {
                f: getattr(m, f).copy()
                for f in ("body_mass", "body_inertia", "geom_friction", "dof_damping")
            }
            self._rand = {
                f: b.expand(f)
                for f in (
                    "body_mass",
                    "body_inertia",
                    "geom_friction",
                    "dof_damping",
                    "actuator_gainprm",
                    "actuator_biasprm",
                )
            }
            self._robot_bodies = self._robot_body_ids()
            obj = OBJECT_BODIES[task]
            self._object_body = m.body(obj).id if obj else -1
        self.max_joint_speed = SafetyConfig().max_joint_speed
        self._arm_inertia = ArmInertia(m, self.index.dof)
        self.mass_matrix = b.bind("M")
        self.torso_pos = self.scratch._torso_pos.copy()
        self.torso_rt = self.scratch._torso_rt.copy()
        self._chains = self._palm_chains()
        ix = self.index
        self._ix_command = tuple(
            np.ascontiguousarray(a, dtype=np.int64) for a in (ix.act_state, ix.act_pd, ix.act_ff)
        )
        self._all_rows = np.arange(n)
        self.whole_ticks = 0
        """Ticks stepped in one call (nothing to run between their substeps)."""
        self._alloc_rows(n)

    # ----------------------------------------------------------------------------- set-up
    def _alloc_rows(self, n: int) -> None:
        """Per-row episode state (filled at each row's reset)."""
        self.kp = np.tile(self.kp0, (n, 1))
        self.kd = np.tile(self.kd0, (n, 1))
        self.latency = np.zeros(n, dtype=np.int64)
        # The command of the previous tick (start, rate, feed-forward), for rows a whole
        # control period late.
        self._late = (np.tile(HOME_Q, (n, 1)), np.zeros((n, 14)), np.zeros((n, 14)))
        self._cur_tau = np.zeros((n, 14))  # the τ_ff / rate of the command the motors run
        self._cur_rate = np.zeros((n, 14))
        self.prev_target = np.tile(HOME_Q, (n, 1))
        self.t = np.zeros(n)
        self.params: list[EpisodeParams] = [EpisodeParams() for _ in range(n)]
        self.object_mass = np.zeros(n)
        self.resistance = np.zeros(n)
        self.layouts: list[dict] = [{} for _ in range(n)]
        self.task_state: list[dict] = [{} for _ in range(n)]
        self.goal_xy = np.zeros((n, 2))  # the episode's target (pick_place) or slot (insert), m
        self.static_views: list[dict] = [{} for _ in range(n)]
        self._profiles: list[list[ForceProfile]] = [[] for _ in range(n)]
        self.forces = np.zeros((n, 2, 3))
        self._forces_on = np.zeros(n, dtype=bool)
        self._seg = {
            k: np.zeros((n, 2) + s)
            for k, s in (("prev", (3,)), ("next", (3,)), ("start", ()), ("len", ()))
        }
        self.alpha = np.full(n, np.nan)

    def _robot_body_ids(self) -> np.ndarray:
        """Bodies of the robot (the pelvis subtree), whose masses ``mass_scale`` scales."""
        m = self.model
        pelvis = m.body("pelvis").id
        ids = [b for b in range(1, m.nbody) if m.body_rootid[b] == pelvis]
        return np.array(ids)

    def _palm_chains(self) -> list[np.ndarray]:
        """Per palm, the dofs of its kinematic chain, leaf first (the order of ``mj_jac``)."""
        m, ix = self.model, self.index
        chains = []
        for k in range(2):
            body = int(ix.hand_bodies[k])
            while body and not m.body_dofnum[body]:
                body = int(m.body_parentid[body])
            dofs = []
            i = int(m.body_dofadr[body] + m.body_dofnum[body] - 1)
            while i >= 0:
                dofs.append(i)
                i = int(m.dof_parentid[i])
            chains.append(np.array(dofs))
        self._root = [int(m.body_rootid[b]) for b in ix.hand_bodies]
        return chains

    # ----------------------------------------------------------------------------- episodes
    def reset_rows(
        self,
        rows: np.ndarray,
        seeds: list[int],
        alphas: np.ndarray,
        param_rngs: list[np.random.Generator],
    ) -> list[np.random.Generator]:
        """Start a new episode in each of ``rows``: the layout and force profiles from
        ``np.random.default_rng(seed)`` exactly as :class:`TeleopSim` draws them, the
        randomised parameters from ``param_rngs``; ``alphas`` (NaN: the base force settings).

        Returns each episode's generator, positioned where :class:`TeleopLoop` hands it on.
        """
        out = []
        for r, seed, alpha, prng in zip(
            rows.tolist(), seeds, alphas.tolist(), param_rngs, strict=True
        ):
            out.append(self._reset_row(r, seed, alpha, prng))
        self.batch.forward(rows, stage=_VEL)
        return out

    def _reset_row(
        self, r: int, seed: int, alpha: float, prng: np.random.Generator
    ) -> np.random.Generator:
        sc = self.scratch
        sc.force_config = (
            self.force_config
            if np.isnan(alpha)
            else dataclasses.replace(self.force_config, alpha=float(alpha))
        )
        rng = np.random.default_rng(seed)
        self.layouts[r] = sc.reset(rng)
        self.torso_pos, self.torso_rt = sc._torso_pos.copy(), sc._torso_rt.copy()
        d, m = sc.data, sc.model
        for f in _STATE_FIELDS:
            self._state[f][r] = getattr(d, f)
        self.qfrc_applied[r] = 0.0
        for f, arr in self._episode_fields.items():
            arr[r] = getattr(m, f)
        base = np.nan if self.force_config.alpha is None else self.force_config.alpha
        self.alpha[r] = base if np.isnan(alpha) else alpha
        self._forces_on[r] = sc.force_config.active
        if self._forces_on[r] and self._cdof is None:
            # Bound now, filled by the forward() that ends this reset and by every step.
            self._cdof = self.batch.bind("cdof")
            self._subtree_com = self.batch.bind("subtree_com")
        self._profiles[r] = list(sc._profiles)
        self._load_segments(r)
        self.forces[r] = 0.0
        self._cur_tau[r] = 0.0
        self._cur_rate[r] = 0.0
        self.prev_target[r] = HOME_Q
        self.t[r] = 0.0
        self.resistance[r] = sc.task.resistance_n()
        self.task_state[r] = _task_state(sc)
        for name in ("target_xy", "slot_xy"):
            if name in self.task_state[r]:
                self.goal_xy[r] = self.task_state[r][name]
        self.static_views[r] = _static_view(sc)
        p = (
            EpisodeParams.draw(self.randomization, prng, self.h)
            if self._randomized
            else EpisodeParams()
        )
        self.params[r] = p
        self._apply_params(r, p)
        self.object_mass[r] = sc.task.object_mass_kg() * p.object_mass_scale
        return rng

    def _apply_params(self, r: int, p: EpisodeParams) -> None:
        self.kp[r] = self.kp0 * p.kp_scale
        self.kd[r] = self.kd0 * p.kd_scale
        self.latency[r] = p.latency_substeps
        self._late[0][r], self._late[1][r], self._late[2][r] = HOME_Q, 0.0, 0.0
        if not self._randomized:
            return
        nom, rd, ix = self._nominal, self._rand, self.index
        mass = nom["body_mass"].copy()
        inertia = nom["body_inertia"].copy()
        mass[self._robot_bodies] *= p.mass_scale
        inertia[self._robot_bodies] *= p.mass_scale
        if self._object_body >= 0:
            mass[self._object_body] *= p.object_mass_scale
            inertia[self._object_body] *= p.object_mass_scale
        rd["body_mass"][r] = mass
        rd["body_inertia"][r] = inertia
        fr = nom["geom_friction"].copy()
        fr[:, 0] *= p.friction
        rd["geom_friction"][r] = fr
        rd["dof_damping"][r] = nom["dof_damping"] * p.damping_scale
        rd["actuator_gainprm"][r, ix.act_pd, 0] = self.kp[r]
        rd["actuator_biasprm"][r, ix.act_pd, 1] = -self.kp[r]
        rd["actuator_biasprm"][r, ix.act_pd, 2] = -self.kd[r]
        self.batch.set_const([r])

    def _load_segments(self, r: int) -> None:
        for k, p in enumerate(self._profiles[r]):
            self._seg["prev"][r, k] = p._prev
            self._seg["next"][r, k] = p._next
            self._seg["start"][r, k] = p._seg_start
            self._seg["len"][r, k] = p._seg_len

    # ----------------------------------------------------------------------------- stepping
    def step(self, q_target: np.ndarray, tau_ff: np.ndarray, grippers: np.ndarray) -> np.ndarray:
        """One control tick for every row: joint targets (n, 14) rad, feed-forward torques
        (n, 14) N·m, gripper closures (n, 2) in [0, 1], all already safe. Returns the mean
        motor torque over the tick (n, 14) N·m."""
        forces_on = bool(self._forces_on.any())
        any_delay = bool(self.latency.any())
        start = self.prev_target
        rate = tick_rate(
            q_target, start, grippers, CONTROL_DT, GRIPPER_OPEN_M, self.index.fingers, self.ctrl
        )
        if not (any_delay or forces_on or tau_ff.any()):
            # Nothing to do between substeps (no late command, no palm force, no τ_ff to
            # bound): the whole tick in one batch call (docs/design.md, "Fourth round").
            self._write_command(self._all_rows, start, rate, tau_ff)
            self.batch.step(nstep=self.substeps, stage=_VEL)
            self.whole_ticks += 1
        else:
            full = np.flatnonzero(self.latency >= self.substeps)
            if full.size:
                # A whole period late: last tick's command starts now, this one waits a tick.
                self._write_command(full, *(x[full] for x in self._late))
                for x, v in zip(self._late, (start, rate, tau_ff), strict=True):
                    x[full] = v[full]
            self._substeps(start, rate, tau_ff, any_delay, forces_on)
        self.prev_target = q_target.copy()
        self.t += CONTROL_DT
        return self._torque.mean()

    def _substeps(
        self, start: np.ndarray, rate: np.ndarray, tau_ff: np.ndarray, delay: bool, forces: bool
    ) -> None:
        """The tick's substeps one call each, with what runs between them: late commands, the
        τ_ff speed bound and the palm forces."""
        inv_inertia = None
        for s in range(self.substeps):
            # The command reaches row r's motors at substep latency[r] (0: at once); until
            # then that row's previous command keeps ramping.
            if not delay:
                if s == 0:
                    self._write_command(self._all_rows, start, rate, tau_ff)
            else:
                now = np.flatnonzero(self.latency == s)
                if now.size:
                    self._write_command(now, start[now], rate[now], tau_ff[now])
            if self._cur_tau.any():
                if inv_inertia is None:  # at the tick's start: its pose, for its substeps
                    inv_inertia = self._arm_inertia.inverse(self.mass_matrix)
                self._bound_feedforward(inv_inertia)
            if forces:
                self._apply_forces(self.t + s * self.h)
            # The last substep ends with mj_step1's stages at the new state (kinematics and
            # sensors for the readers); the batch continues the next tick's first step from
            # them, so they cost nothing extra (docs/design.md, "Fourth round").
            last = s == self.substeps - 1
            self.batch.step(stage=_VEL if last else 0)

    def _write_command(
        self, rows: np.ndarray, prev: np.ndarray, rate: np.ndarray, tau: np.ndarray
    ) -> None:
        """The PD command of ``rows`` (M,): ramp from ``prev`` (M, 14) rad at ``rate`` (rad/s),
        feed-forward torque ``tau`` (N·m; the motor gets τ_ff + Kd·rate)."""
        command_rows(
            rows, prev, rate, tau, self.kd, self._ix_command, self.act, self.ctrl,
            self._cur_tau, self._cur_rate,
        )  # fmt: skip

    def _bound_feedforward(self, inv_inertia: np.ndarray) -> None:
        """TeleopSim's per-substep τ_ff speed bound, for every row, from the velocities now and
        the arms' inverse inertia ``inv_inertia`` (n, 2, 7, 7)."""
        ix = self.index
        tau = bound_feedforward(
            self._cur_tau,
            self.qvel[:, ix.dof],
            inv_inertia,
            TORQUE_LIMITS,
            self.max_joint_speed,
            self.h,
        )
        self.ctrl[:, ix.act_ff] = tau + self.kd * self._cur_rate

    def _apply_forces(self, t: np.ndarray) -> None:
        """Palm forces at times ``t`` (n,) s into ``qfrc_applied`` as ``mj_applyFT`` adds them:
        ``Jᵀ F`` at the palm sites of the last kinematics pass."""
        self._advance_segments(t)
        seg, c = self._seg, self.force_config
        tt = t[:, None]
        tau = tt - seg["start"]
        r = c.ramp_s
        ramp = (r > 0) & (tau < r)
        frac = (tau / r) if r > 0 else np.zeros_like(tau)
        f = np.where(
            ramp[..., None],
            seg["prev"] + (seg["next"] - seg["prev"]) * frac[..., None],
            seg["next"],
        )
        f = np.where((tt < c.start_delay_s)[..., None] | ~self._forces_on[:, None, None], 0.0, f)
        self.forces = f
        qfrc = np.zeros((self.n, self.model.nv))
        cdof, com = self._cdof, self._subtree_com
        assert cdof is not None and com is not None
        for k in range(2):
            dofs = self._chains[k]
            point = self.site_xpos[:, self.index.palm_sites[k]]
            offset = point - com[:, self._root[k]]
            cd = cdof[:, dofs]  # (n, 7, 6)
            ang, lin = cd[..., :3], cd[..., 3:]
            ox, oy, oz = (offset[:, None, i] for i in range(3))
            jx = lin[..., 0] + (ang[..., 1] * oz - ang[..., 2] * oy)
            jy = lin[..., 1] + (ang[..., 2] * ox - ang[..., 0] * oz)
            jz = lin[..., 2] + (ang[..., 0] * oy - ang[..., 1] * ox)
            fk = f[:, k]
            q = jx * fk[:, 0:1]
            q = q + jy * fk[:, 1:2]
            q = q + jz * fk[:, 2:3]
            qfrc[:, dofs] += q
        self.qfrc_applied[:] = qfrc

    def _advance_segments(self, t: np.ndarray) -> None:
        seg = self._seg
        due = (t[:, None] >= self.force_config.start_delay_s) & (
            t[:, None] >= seg["start"] + seg["len"]
        )
        due &= self._forces_on[:, None]
        if not due.any():
            return
        for r in np.flatnonzero(due.any(axis=1)).tolist():
            for k, p in enumerate(self._profiles[r]):
                if due[r, k]:
                    p.force(float(t[r]))  # draws the new segment(s) in the single env's order
            self._load_segments(r)

    # ----------------------------------------------------------------------------- reading
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """True arm joint positions and velocities, (n, 14) each."""
        return self.qpos[:, self.index.qpos], self.qvel[:, self.index.dof]

    def box_touched(self) -> np.ndarray:
        """(n,) bool: a finger pad touches the box (pick_place; False elsewhere)."""
        if not self._touch:
            return np.zeros(self.n, dtype=bool)
        return (self.sensordata[:, : len(self._touch)] > 0).any(axis=1)


def _task_state(sim: TeleopSim) -> dict:
    """The per-episode numbers a task's success and views read (copied from its instance)."""
    t = sim.task
    out: dict = {}
    for name in ("target_xy", "slot_xy", "hinge_xy"):
        if hasattr(t, name):
            out[name] = np.array(getattr(t, name), dtype=float)
    return out


def _static_view(sim: TeleopSim) -> dict:
    """The operator's view of the objects that do not move in an episode (torso frame)."""
    view = sim.scene_state().objects
    moving = {"box", "rod"}
    return {
        "poses": {k: v for k, v in view.poses.items() if k not in moving},
        "scalars": dict(view.scalars),
    }


__all__ = ["OBJECT_BODIES", "BatchScene", "EpisodeParams"]

"""MuJoCo's passive viewer for ``--viewer``, showing the visual-mesh model of the scene.

The session always simulates (and records) the training model: with the meshes the compiled
model is ~70 MB, which would be the attachment of every episode, and a different model hash. The
physics of both is the same (collision primitives, same inertias), so the viewer shows a mirror:
the visual model's state copied from the simulated one and its kinematics recomputed.
"""

from __future__ import annotations

import os

import mujoco

from teleop_data.sim import TeleopSim


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class ViewerMirror:
    """The visual model of ``task`` kept in the pose of a simulated ``MjData``."""

    def __init__(self, task: str, model: mujoco.MjModel) -> None:
        self.model = TeleopSim(task, visual=True).model
        self.data = mujoco.MjData(self.model)
        for name in ("nq", "nv", "nmocap"):
            if getattr(self.model, name) != getattr(model, name):
                raise RuntimeError(
                    f"the visual model of {task} differs from the simulated one in {name}"
                )
        self._viewer = None

    def sync_from(self, data: mujoco.MjData) -> None:
        """Copy the simulated pose (joints, mocap bodies) and recompute the kinematics."""
        d = self.data
        d.qpos[:] = data.qpos
        d.qvel[:] = data.qvel
        d.mocap_pos[:] = data.mocap_pos
        d.mocap_quat[:] = data.mocap_quat
        d.time = data.time
        mujoco.mj_kinematics(self.model, d)

    def open(self) -> ViewerMirror:
        """Launch the passive viewer (needs a display)."""
        import mujoco.viewer

        self._viewer = mujoco.viewer.launch_passive(self.model, self.data)
        return self

    @property
    def running(self) -> bool:
        return self._viewer is not None and self._viewer.is_running()

    def show(self, data: mujoco.MjData) -> None:
        """Mirror ``data`` and redraw (a no-op once the window is closed)."""
        if not self.running:
            return
        with self._viewer.lock():
            self.sync_from(data)
        self._viewer.sync()

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

"""The operators' per-tick views in the batched environment against the eager per-slot view
they replace: same time, hands and objects, bit for bit, for every task."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_data.contract import TASKS
from teleop_data.vec_env import G1TeleopVecEnv
from teleop_data.vector.scene import TickScene


def _eager(env: G1TeleopVecEnv, slot: int):
    """The view as the batched environment built it per slot before (copies, dicts)."""
    _, _, sc, reader = env._groups[env._group_of[slot]]
    row = int(env._row_of[slot])
    static = sc.static_views[row]
    poses, scalars = dict(static["poses"]), dict(static["scalars"])
    if reader.task == "door":
        scalars["door_angle"] = float(sc.qpos[row, reader._qadr])
    else:
        name = "box" if reader.task == "pick_place" else "rod"
        poses[name] = (reader._obj_pos[row].copy(), reader._obj_quat[row].copy())
    return (
        float(env._t[slot]),
        env._hand_pos[slot].copy(),
        env._hand_quat[slot].copy(),
        poses,
        scalars,
    )


@pytest.mark.parametrize("tasks", [*TASKS, "all"])
def test_tick_scenes_match_the_eager_views(tasks):
    env = G1TeleopVecEnv(num_envs=4, tasks=tasks, nthread=1)
    obs, info = env.reset(seed=3)
    hold = np.concatenate([info["q"], np.zeros((4, 14))], axis=1)
    for _ in range(60):
        env.step(hold)
    idx = np.array([3, 0, 2])
    scenes = env._scenes(idx)
    for slot, scene in zip(idx.tolist(), scenes, strict=True):
        assert isinstance(scene, TickScene)
        assert not np.shares_memory(scene.hand_pos, env._hand_pos)
        t, hand_pos, hand_quat, poses, scalars = _eager(env, slot)
        assert scene.t == t and type(scene.t) is float
        assert hand_pos.tobytes() == scene.hand_pos.tobytes()
        assert hand_quat.tobytes() == scene.hand_quat.tobytes()
        assert scene.objects.scalars == scalars
        assert sorted(scene.objects.poses) == sorted(poses)
        for name, (p, q) in poses.items():
            got_p, got_q = scene.objects.poses[name]
            assert np.asarray(got_p).tobytes() == np.asarray(p).tobytes(), name
            assert (q is None and got_q is None) or got_q.tobytes() == q.tobytes(), name
    # The next tick writes new arrays: the views keep what was seen.
    before = scenes[0].hand_pos.copy()
    env.step(hold)
    assert scenes[0].hand_pos.tobytes() == before.tobytes()

"""Smaller pieces: the /tf wire encoder, scene geometry, packing, inputs and keys, the output
folder checks and lock, the status line, the viewer mirror."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

from recorders.encode import FrameTransformsEncoder, scene_update, timestamp_field
from recorders.inputs import KeyButtons, make_input
from recorders.packing import button_mask, button_names
from recorders.status import StatusLine
from recorders.storage import FolderLock, OutputDirError, episode_index, prepare_output_dir
from teleop_data.vr_input import ControllerFrame, HandInput


def _reference_tf(frames, t_ns, pos, quat) -> FrameTransforms:
    msg = FrameTransforms()
    for i, (parent, child) in enumerate(frames):
        tr = msg.transforms.add(parent_frame_id=parent, child_frame_id=child)
        tr.timestamp.FromNanoseconds(t_ns)
        tr.translation.x, tr.translation.y, tr.translation.z = pos[i]
        tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z = quat[i]
    return msg


@pytest.mark.parametrize("t_ns", [0, 7, 999_999_999, 1_000_000_000, 25_020_000_000, 2**62])
def test_tf_wire_encoding_equals_the_message_api(t_ns: int) -> None:
    frames = [("world", "torso_link"), ("torso_link", "left_palm"), ("world", "ü" * 100)]
    rng = np.random.default_rng(t_ns % 1000)
    pos, quat = rng.normal(size=(3, 3)), rng.normal(size=(3, 4))
    pos[1] = 0.0  # zeros are written explicitly; parsers must see them as defaults
    enc = FrameTransformsEncoder(frames)
    got = FrameTransforms.FromString(enc.encode(t_ns, pos, quat))
    assert got == _reference_tf(frames, t_ns, pos, quat)
    assert enc.encode(t_ns, pos, quat) == enc.encode(t_ns, pos, quat)


def test_timestamp_field_matches_protobuf() -> None:
    from google.protobuf.timestamp_pb2 import Timestamp

    for t in (0, 1, 10**9 + 5, 123456789012345):
        ts = Timestamp()
        ts.FromNanoseconds(t)
        body = ts.SerializeToString()
        assert timestamp_field(1, t) == bytes([0x0A, len(body)]) + body


def test_scene_update_draws_every_primitive_kind() -> None:
    q = [1.0, 0.0, 0.0, 0.0]
    geoms = [
        {
            "frame": "world",
            "name": "floor",
            "type": 0,
            "size": [0, 0, 0.05],
            "pos": [0, 0, 0],
            "quat": q,
            "rgba": [0.3, 0.3, 0.3, 1],
        },
        {
            "frame": "box",
            "name": "b",
            "type": 6,
            "size": [0.03, 0.03, 0.05],
            "pos": [0, 0, 0],
            "quat": q,
            "rgba": [1, 0, 0, 1],
        },
        {
            "frame": "l",
            "name": "c",
            "type": 3,
            "size": [0.02, 0.1, 0],
            "pos": [0, 0, 0.1],
            "quat": q,
            "rgba": [0, 1, 0, 1],
        },
        {
            "frame": "l",
            "name": "s",
            "type": 2,
            "size": [0.05, 0, 0],
            "pos": [0, 0, 0],
            "quat": q,
            "rgba": [0, 0, 1, 1],
        },
        {
            "frame": "l",
            "name": "y",
            "type": 5,
            "size": [0.04, 0.2, 0],
            "pos": [0, 0, 0],
            "quat": q,
            "rgba": [0, 0, 1, 1],
        },
        {
            "frame": "m",
            "name": "mesh",
            "type": 7,
            "size": [1, 1, 1],
            "pos": [0, 0, 0],
            "quat": q,
            "rgba": [0, 0, 1, 1],
        },
    ]
    upd = scene_update(geoms)
    ents = {e.frame_id: e for e in upd.entities}
    assert set(ents) == {"world", "box", "l"}  # the mesh-only frame has nothing drawable
    assert ents["world"].cubes[0].size.x == 4.0  # an infinite plane becomes a 4 m floor
    assert [ents["box"].cubes[0].size.x, ents["box"].cubes[0].size.z] == [0.06, 0.1]
    cap = ents["l"]
    assert len(cap.cylinders) == 2 and len(cap.spheres) == 3  # capsule = cylinder + 2 caps
    assert cap.cylinders[0].size.z == pytest.approx(0.2)
    assert sorted(s.pose.position.z for s in cap.spheres[:2]) == pytest.approx([0.0, 0.2])


def test_button_masks_round_trip() -> None:
    for buttons, right in (
        (frozenset(), False),
        (frozenset({"X", "Y"}), False),
        (frozenset({"A", "thumbstick"}), True),
        (frozenset({"B"}), True),
    ):
        assert set(button_names(button_mask(buttons), right)) == buttons


def _frame(seq: int, buttons=frozenset()) -> ControllerFrame:
    h = HandInput(position=[0, 1, 0], orientation=[1, 0, 0, 0])
    r = HandInput(position=[0, 1, 0], orientation=[1, 0, 0, 0], buttons=buttons)
    return ControllerFrame(left=h, right=r, device_time=seq * 0.011, seq=seq)


class _Frames:
    def __init__(self) -> None:
        self.seq = 0

    def reset(self, scene, rng) -> None:
        self.seq = 0

    def poll(self, t, scene):
        self.seq += 1
        return [_frame(self.seq)]


def test_key_buttons_press_once_through_the_frames() -> None:
    from teleop_data.vr_input import ButtonEdges

    kb = KeyButtons(_Frames(), hold_frames=2)
    edges = ButtonEdges()
    seen = []
    kb.reset(None, np.random.default_rng(0))
    for i in range(8):
        if i == 2:
            kb.press("A")
            kb.press("X")
        for f in kb.poll(0.0, None):
            seen.append(sorted(edges.update(f)))
    assert seen.count(["A", "X"]) == 1 and sum(map(len, seen)) == 2
    with pytest.raises(ValueError, match="unknown episode button"):
        kb.press("Z")


def test_inputs() -> None:
    assert make_input("scripted", "door").human is False
    webxr = make_input("webxr", "door", port=0)  # its server starts with the first episode
    assert webxr.human is True and webxr.on_tick is not None and webxr.close is not None
    with pytest.raises(ValueError, match="takes no options"):
        make_input("scripted", "door", port=0)
    with pytest.raises(ValueError, match="valid: scripted, webxr"):
        make_input("leap", "door")


def test_output_folder_checks(tmp_path) -> None:
    assert prepare_output_dir(tmp_path / "a" / "b", 0) == (tmp_path / "a" / "b").resolve()
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputDirError, match="exists and is not a folder"):
        prepare_output_dir(f, 0)
    with pytest.raises(OutputDirError, match="cannot create the output folder"):
        prepare_output_dir(f / "sub", 0)
    with pytest.raises(OutputDirError, match="MiB free"):
        prepare_output_dir(tmp_path, 2**62)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".write-probe")]


def test_folder_lock_is_exclusive(tmp_path) -> None:
    with FolderLock(tmp_path):
        with pytest.raises(OutputDirError, match=f"in use .*pid {os.getpid()}"):
            FolderLock(tmp_path).acquire()
    with FolderLock(tmp_path):  # released: free again
        pass


def test_episode_names() -> None:
    assert episode_index("episode_000012.mcap.part") == 12
    assert episode_index("episode_x.mcap") is None and episode_index("manifest.json") is None


def test_status_line_modes() -> None:
    s = io.StringIO()
    line = StatusLine(s, interval_s=0, tty=False)
    line.update("a")
    line.update("b")
    line.message("done")
    assert s.getvalue() == "a\nb\ndone\n"
    t = io.StringIO()
    line = StatusLine(t, tty=True, tty_interval_s=0)
    line.update("a")
    line.update("b")
    line.close()
    assert t.getvalue() == "\ra\x1b[K\rb\x1b[K\n"


def test_viewer_mirror_follows_the_simulation(scene) -> None:
    from recorders.viewer import ViewerMirror

    sim = scene.sim
    scene.loop.reset(5)
    for _ in range(5):
        scene.loop.tick()
    mirror = ViewerMirror("pick_place", sim.model)
    mirror.sync_from(sim.data)
    for b in range(sim.model.nbody):
        vb = mirror.model.body(sim.model.body(b).name).id
        assert np.allclose(mirror.data.xpos[vb], sim.data.xpos[b], atol=1e-12)
    assert mirror.model.ngeom > sim.model.ngeom  # the meshes are there


def _tick_with(scene, **changes):
    import dataclasses

    scene.loop.reset(1)
    rec = None
    while rec is None or not rec.frames:
        rec = scene.loop.tick()
    return dataclasses.replace(rec, **changes)


@pytest.mark.parametrize("n_frames", [0, 1, 7])
def test_pack_unpack_round_trip(scene, n_frames: int) -> None:
    from recorders.packing import TickPacker, frame_hand, unpack

    base = _tick_with(scene)
    frames = [base.frames[0]] * n_frames
    rec = _tick_with(
        scene, frames=frames, reasons=("left: hold", "right: ü"), events=("save", "mark_fail")
    )
    d = scene.sim.data
    packer = TickPacker(scene.sim.model.nbody - 1)
    raw = (np.arange(14.0), -np.arange(14.0))
    u = unpack(packer.layout, packer.pack(rec, raw, 42, 3, d.xpos[1:], d.xquat[1:]))
    assert u.tick == 42 and u.t == rec.t and u.head[4] == 3 and u.head[7] == 1.0
    get = packer.layout.get
    assert np.array_equal(get(u.fixed, "q"), rec.q)
    assert np.array_equal(get(u.fixed, "observation_environment_state"), rec.obs.environment_state)
    assert np.array_equal(get(u.fixed, "target_quat"), rec.target_quat.ravel())
    assert np.array_equal(get(u.fixed, "tau_raw"), raw[1])
    assert np.array_equal(get(u.fixed, "body_quat"), d.xquat[1:].ravel())
    assert u.engaged == rec.engaged.tolist() and u.held == rec.held.tolist()
    assert u.reasons == ["left: hold", "right: ü"] and u.events == ["save", "mark_fail"]
    assert len(u.frame_poses) == n_frames
    for pose, sc, f in zip(u.frame_poses, u.frame_scalars, frames, strict=True):
        assert sc[0] == f.device_time and sc[1] == f.seq
        p, q, (grip, trigger, mask, tracked, emulated) = frame_hand(pose, sc, 1)
        assert np.array_equal(p, f.right.position) and np.array_equal(q, f.right.orientation)
        assert (grip, trigger, tracked, emulated) == (
            f.right.grip,
            f.right.trigger,
            f.right.tracked,
            f.right.emulated_position,
        )
        assert set(button_names(mask, True)) == set(f.right.buttons)


def test_pack_refuses_a_changed_dtype(scene) -> None:
    from recorders.packing import TickPacker

    rec = _tick_with(scene)
    rec = _tick_with(scene, q=rec.q.astype(np.float32))
    d = scene.sim.data
    with pytest.raises(ValueError, match="unexpected dtype or size"):
        TickPacker(scene.sim.model.nbody - 1).pack(rec, None, 0, 0, d.xpos[1:], d.xquat[1:])

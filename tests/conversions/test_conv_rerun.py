"""``inspect-episode``: the saved .rrd loads back with rerun-sdk and holds the expected entities
and rows; a dataset episode's forward kinematics reproduces the recording's /tf."""

from __future__ import annotations

import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
from conv_helpers import REPO_ID

from conversions.cli import inspect_main

SIDES = ("left", "right")


def _rows(path: Path) -> dict[str, dict[str, int]]:
    """Rows per entity path in a saved recording: {"static": n, "temporal": n}."""
    out: dict[str, dict[str, int]] = defaultdict(lambda: {"static": 0, "temporal": 0})
    try:
        from rerun.experimental import RrdReader

        chunks = RrdReader(str(path)).store().stream()
    except ImportError:  # older rerun-sdk
        import rerun as rr

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            chunks = rr.recording.load_recording(path).chunks()
    for c in chunks:
        out[str(c.entity_path)]["static" if c.is_static else "temporal"] += c.num_rows
    return dict(out)


def _check(rows: dict, n: int, n_events: int) -> None:
    must_move = [
        "/world/bodies/torso_link",
        "/world/bodies/left_elbow_link",
        "/world/bodies/right_gripper",
        "/world/bodies/box",
    ]
    for e in must_move:
        assert rows[e]["temporal"] == n, e
    meshes = [e for e in rows if e.startswith("/world/bodies/left_elbow_link/")]
    assert meshes and all(rows[m]["static"] >= 1 for m in meshes)
    assert rows["/world/scene/table_top"]["static"] >= 1
    for side in SIDES:
        for what in ("target", "actual"):
            assert rows[f"/world/hands/{side}/{what}"]["temporal"] == n
            assert rows[f"/world/hands/{side}/{what}_trace"]["static"] == 1
        assert rows[f"/world/forces/{side}"]["temporal"] == n
        for kind in ("position", "velocity", "torque", "target", "tracking", "force", "gripper"):
            e = f"/plots/{kind}/{side}"
            assert rows[e]["temporal"] == n and rows[e]["static"] == 1, e
    assert rows["/events"]["temporal"] == n_events


def test_mcap_episode_to_rrd(session, recording, tmp_path: Path, capsys) -> None:
    out = tmp_path / "ep.rrd"
    assert inspect_main([str(session.files[0]), "--save", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    rows = _rows(out)
    n = len(recording.ticks)
    _check(rows, n, len(recording.events) + len(recording.logs))
    # The G1 meshes: every arm link has its visual mesh as a static child.
    links = [e for e in rows if e.count("/") == 3 and e.startswith("/world/bodies/left_")]
    assert len(links) >= 7


def test_dataset_episode_to_rrd(dataset_root: Path, session, tmp_path: Path) -> None:
    from conversions.dataset import load_provenance

    out = tmp_path / "ds.rrd"
    args = [str(dataset_root), "--episode", "1", "--repo-id", REPO_ID, "--save", str(out)]
    assert inspect_main(args) == 0
    frames = load_provenance(dataset_root)[1]["frames"]
    rows = _rows(out)
    _check(rows, frames, rows["/events"]["temporal"])
    assert rows["/events"]["temporal"] >= 2  # start and end at least


def test_dataset_forward_kinematics_matches_the_recorded_tf(dataset_root: Path, session) -> None:
    """FK from observation.state (before tick k) equals /tf after tick k − 1, to float32."""
    from conversions.rerun_view import view_from_dataset, view_from_mcap

    a = view_from_mcap(session.files[0])
    b = view_from_dataset(dataset_root, 0, REPO_ID)
    for name in ("left_wrist_yaw_link", "right_gripper", "right_elbow_link", "box"):
        i, j = a.bodies.index(name), b.bodies.index(name)
        dp = np.abs(a.bodies.pos[:-1, i] - b.bodies.pos[1:, j]).max()
        dots = np.abs(np.sum(a.bodies.quat[:-1, i] * b.bodies.quat[1:, j], axis=-1))
        assert dp < 1e-6, (name, dp)
        assert np.arccos(np.clip(dots, -1, 1)).max() * 2 < 1e-5, name


def test_dataset_episode_out_of_range(dataset_root: Path, tmp_path: Path, capsys) -> None:
    rc = inspect_main([str(dataset_root), "--episode", "7", "--save", str(tmp_path / "x.rrd")])
    assert rc == 1 and "has 2 episode(s)" in capsys.readouterr().err


def test_collision_primitives_instead_of_meshes(session, tmp_path: Path) -> None:
    out = tmp_path / "prims.rrd"
    assert inspect_main([str(session.files[0]), "--no-meshes", "--save", str(out)]) == 0
    rows = _rows(out)
    assert any("collision" in e for e in rows)


def test_tracking_is_plotted_only_while_the_arm_is_engaged(session, recording) -> None:
    from conversions.rerun_view import view_from_mcap
    from teleop_data.episode_view import tracking_cm

    view = view_from_mcap(session.files[0])
    engaged = recording.ticks.engaged
    np.testing.assert_array_equal(view.engaged, engaged)
    assert engaged[:, 1].any() and not engaged.all()  # the session engages and releases
    for arm in (0, 1):
        err = tracking_cm(view, arm)
        assert np.isnan(err[~engaged[:, arm]]).all()
        sl = slice(7 * arm, 7 * arm + 3)
        want = 100 * np.linalg.norm(
            recording.ticks.target[:, sl] - recording.ticks.hand[:, sl], axis=1
        )
        np.testing.assert_allclose(err[engaged[:, arm]], want[engaged[:, arm]], rtol=1e-12)

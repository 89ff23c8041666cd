"""The direct LeRobot v3 writer (conversions.dataset_writer) against LeRobot's own pieces:
statistics bit-equal to ``compute_episode_stats``, edges and bins equal to numpy's linspace and
histogram, and whole datasets (create, resume, file rollover) equal to LeRobot's writer's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conv_helpers import assert_equivalent_datasets

from conversions.dataset_writer import (
    N_BINS,
    DatasetWriter,
    _bins,
    _edges,
    episode_stats,
)

REPO = "local/writer_test"
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (5,), "names": None},
    "action": {"dtype": "float32", "shape": (3,), "names": None},
    "privileged.flag": {"dtype": "float32", "shape": (1,), "names": None},
}


def _lerobot_stats(columns: dict[str, np.ndarray]) -> dict:
    from lerobot.datasets.compute_stats import compute_episode_stats

    feats = {k: {"dtype": str(v.dtype), "shape": v.shape[1:] or (1,)} for k, v in columns.items()}
    return compute_episode_stats(dict(columns), feats)


def _assert_same_stats(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert list(a[k]) == list(b[k]), k
        for s in a[k]:
            assert a[k][s].dtype == b[k][s].dtype and a[k][s].shape == b[k][s].shape, (k, s)
            np.testing.assert_array_equal(a[k][s], b[k][s], err_msg=f"{k}/{s}")


def _columns(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    x = rng.normal(size=(n, 6)).astype(np.float32)
    x[:, 1] = 0.25  # constant: every bin edge equal to the next up to 1e-10
    x[:, 2] = np.round(x[:, 2], 1)  # many ties, values on bin edges
    x[: n // 2, 3] = -0.0
    x[:, 4] *= 1e4
    return {
        "observation.state": x,
        "privileged.flag": (rng.random(n) > 0.5).astype(np.float32).reshape(n, 1),
        "timestamp": np.arange(n) / 50,  # float64, 1-D, as LeRobot's buffer holds it
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, 3, dtype=np.int64),
    }


@pytest.mark.parametrize("n", [1, 2, 3, 57, 431])
def test_episode_stats_equal_lerobots_bit_for_bit(n: int) -> None:
    cols = _columns(np.random.default_rng(n), n)
    _assert_same_stats(episode_stats(cols), _lerobot_stats(cols))


def test_edges_equal_numpys_linspace_row_by_row() -> None:
    rng = np.random.default_rng(0)
    for dtype in (np.float32, np.float64):
        lo = rng.normal(size=7).astype(dtype)
        hi = lo + rng.random(7).astype(dtype) * 10
        hi[2] = lo[2]  # a constant row takes linspace's step == 0 path
        got = _edges(lo, hi)
        assert got.dtype == dtype
        for i in range(lo.size):
            np.testing.assert_array_equal(got[i], np.linspace(lo[i], hi[i], N_BINS + 1))


def test_bins_count_what_numpys_histogram_counts() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 4)).astype(np.float32)
    x[:, 3] = 1.5
    lo, hi = x.min(axis=0) - 1e-10, x.max(axis=0) + 1e-10
    edges = _edges(lo, hi)
    x[:7, 0] = edges[0, [0, 1, 17, 2500, 4999, 5000, 5000]]  # values exactly on edges
    x[7, 0] = edges[0, 0] - 1.0  # outside: not counted
    bins = _bins(x, edges)
    for i in range(4):
        counts = np.bincount(bins[i][bins[i] < N_BINS], minlength=N_BINS)
        np.testing.assert_array_equal(counts, np.histogram(x[:, i], bins=edges[i])[0])
    assert bins[0, 7] == N_BINS


def _frames(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {k: rng.normal(size=(n, *ft["shape"])).astype(np.float32) for k, ft in FEATURES.items()}


def _write_lerobot(root: Path, episodes, resume: bool, **kw) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if resume:
        ds = LeRobotDataset.resume(REPO, root=root, video_backend="pyav")
    else:
        ds = LeRobotDataset.create(
            REPO, fps=50, features=FEATURES, root=root, use_videos=False, robot_type="g1", **kw
        )
    for frames, task in episodes:
        n = next(iter(frames.values())).shape[0]
        for i in range(n):
            ds.add_frame({**{k: v[i] for k, v in frames.items()}, "task": task})
        ds.save_episode()
    ds.finalize()


def _write_direct(root: Path, episodes, resume: bool, **kw) -> None:
    if resume:
        w = DatasetWriter.resume(root, REPO)
    else:
        w = DatasetWriter.create(root, REPO, 50, FEATURES, "g1", **kw)
    for frames, task in episodes:
        w.add_episode(frames, task)
    w.finalize()


def test_a_dataset_created_then_resumed_equals_lerobots(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    first = [(_frames(rng, 40), "pick"), (_frames(rng, 33), "door"), (_frames(rng, 2), "pick")]
    later = [(_frames(rng, 25), "insert"), (_frames(rng, 31), "door")]
    for write, name in ((_write_lerobot, "lerobot"), (_write_direct, "direct")):
        write(tmp_path / name, first, resume=False)
        write(tmp_path / name, later, resume=True)
    assert_equivalent_datasets(tmp_path / "direct", tmp_path / "lerobot")
    # Resumed writing starts new data and episode files, as LeRobot's does.
    assert (tmp_path / "direct" / "data" / "chunk-000" / "file-001.parquet").is_file()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=tmp_path / "direct", video_backend="pyav")
    assert ds.num_episodes == 5 and ds.num_frames == 131
    item = ds[40 + 33 + 2 + 3]  # frame 3 of the first resumed episode
    np.testing.assert_array_equal(item["action"].numpy(), later[0][0]["action"][3])
    assert item["task"] == "insert" and int(item["episode_index"]) == 3


def test_a_full_data_file_rolls_over_into_the_next(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    eps = [(_frames(rng, 9000), "pick") for _ in range(4)]  # ~0.4 MB each, random floats
    _write_direct(tmp_path / "ds", eps, resume=False, data_files_size_in_mb=1)
    files = sorted((tmp_path / "ds" / "data" / "chunk-000").glob("*.parquet"))
    assert len(files) >= 2
    meta = pq.read_table(tmp_path / "ds" / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert (
        meta["data/file_index"].to_pylist()[0] == 0 and meta["data/file_index"].to_pylist()[-1] > 0
    )

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=tmp_path / "ds", video_backend="pyav")
    assert ds.num_frames == 36000
    np.testing.assert_array_equal(
        ds[27000 + 5]["observation.state"].numpy(), eps[3][0]["observation.state"][5]
    )


def test_bad_frames_are_refused_naming_the_feature(tmp_path: Path) -> None:
    w = DatasetWriter.create(tmp_path / "ds", REPO, 50, FEATURES, "g1")
    good = _frames(np.random.default_rng(4), 5)
    with pytest.raises(
        ValueError, match=r"action: got float64 \(5, 3\), the dataset needs float32"
    ):
        w.add_episode({**good, "action": good["action"].astype(np.float64)}, "t")
    with pytest.raises(ValueError, match="same, non-zero number of frames"):
        w.add_episode({**good, "action": good["action"][:4]}, "t")
    with pytest.raises(ValueError, match="lack the feature 'action'"):
        w.add_episode({k: v for k, v in good.items() if k != "action"}, "t")
    with pytest.raises(ValueError, match="lacks"):
        w.add_episode({**good, "extra": good["action"]}, "t")
    w.finalize()
    with pytest.raises(RuntimeError, match="after finalize"):
        w.add_episode(good, "t")
    image = {"cam": {"dtype": "image", "shape": (8, 8, 3), "names": None}}
    with pytest.raises(ValueError, match=r"numeric features only; not: \['cam'\]"):
        DatasetWriter.create(tmp_path / "img", REPO, 50, image)

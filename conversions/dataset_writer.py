"""A LeRobot v3 dataset writer for numeric episodes, ~20× faster than LeRobot 0.6.1's own.

``LeRobotDataset.save_episode`` spends ~150 ms on a 430-frame episode of this contract here:
``datasets.Dataset.from_dict`` encodes every value as a Python object and fingerprints the
table with dill, the per-episode statistics build one 5,000-bin histogram per dimension in a
Python loop, and the task index is looked up once per frame through pandas. This writer makes
the same files from the same frames without those costs:

- the episode's Arrow table is built column by column from the numpy arrays, with the schema
  (and its ``huggingface`` metadata) LeRobot derives from the features, and appended to the data
  parquet file as LeRobot does (snappy, one row group per episode, a new file when
  ``data_files_size_in_mb`` would be exceeded; dictionary encoding only where it pays, see
  :data:`DICTIONARY_COLUMNS`);
- :func:`episode_stats` computes LeRobot's per-episode statistics (min, max, mean, std, count
  and the histogram quantiles q01…q99 of ``RunningQuantileStats``) with the same arithmetic,
  the histograms counted for all dimensions at once;
- the metadata goes through LeRobot's own pieces: ``LeRobotDatasetMetadata`` creates or loads
  ``info.json``, tasks are registered with ``save_episode_tasks``, episode rows are flattened
  like LeRobot's and dataset statistics aggregated with ``aggregate_stats``.

Only numeric features are supported (no images or videos: :func:`supports` says which).
``tests/conversions/test_conv_writer.py`` checks the result against LeRobot's writer on the
same frames: identical data parquet tables, episode rows and tasks, the statistics equal to
~1e-7 (the dataset-level aggregate is one weighted sum instead of LeRobot's running pairwise
one), and that ``LeRobotDataset`` reads it back.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
"""The quantiles LeRobot 0.6.1 stores (``compute_stats.DEFAULT_QUANTILES``)."""
N_BINS = 5000
"""Histogram bins per dimension of LeRobot's ``RunningQuantileStats``."""
DICTIONARY_COLUMNS = ("episode_index", "task_index")
"""Data columns written with dictionary encoding (LeRobot tries it on every column; on float
columns it is discarded after costing half the write time, and the files come out larger)."""
NUMERIC = ("float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool")


def supports(features: Mapping[str, dict]) -> bool:
    """Whether every feature is numeric (this writer has no image or video path)."""
    return all(ft.get("dtype") in NUMERIC for ft in features.values())


# ----------------------------------------------------------------------------- statistics
def _edges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(D, N_BINS+1) bin edges: ``np.linspace(lo[i], hi[i], N_BINS + 1)`` for every i, with
    numpy's own arithmetic per row (a single linspace over all rows would take its
    ``step == 0`` path for every row as soon as one row is constant)."""
    div = N_BINS
    delta = hi - lo
    step = delta / div
    y = np.broadcast_to(np.arange(0, N_BINS + 1, dtype=lo.dtype), (lo.size, N_BINS + 1))
    zero = step == 0
    out = y * step[:, None]
    if zero.any():
        out[zero] = (y[zero] / div) * delta[zero, None]
    out += lo[:, None]
    out[:, -1] = hi
    return out


def _bins(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(D, n) histogram bin of every value of ``x`` (n, D) among ``edges`` (D, N_BINS+1), with
    ``np.histogram``'s rule: bin j holds edges[j] ≤ v < edges[j+1], the last bin is closed on
    the right (so it also takes every value of a column whose edges all coincide), and values
    outside the edges get N_BINS (not counted)."""
    out = np.empty((x.shape[1], x.shape[0]), dtype=np.intp)
    for i in range(x.shape[1]):
        col, e = x[:, i], edges[i]
        b = np.searchsorted(e, col, side="right") - 1
        np.minimum(b, N_BINS - 1, out=b)
        b[(col < e[0]) | (col > e[-1]) | np.isnan(col)] = N_BINS
        out[i] = b
    return out


def _quantiles(
    bins: np.ndarray, edges: np.ndarray, count: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``RunningQuantileStats._compute_quantiles`` for all dimensions at once, from the bin of
    every value (``bins`` (D, n)) instead of the histogram: per quantile q, the first bin whose
    cumulative count reaches q·count (the bin of the ⌈q·count⌉-th smallest value), linearly
    interpolated inside it by the counts before and in that bin. Per quantile: the values
    (D,) float64, and which of them are a bin edge as such (LeRobot's array of them comes out
    in the edges' dtype when every value of a feature is one)."""
    d, n = bins.shape
    srt = np.sort(bins, axis=1)
    # Rows made one sorted array (row r's bins offset by r·(N_BINS+1)), so the counts before
    # and in a bin are two searchsorted calls for all rows at once.
    base = np.arange(d) * (N_BINS + 1)
    keys = (srt + base[:, None]).ravel()
    out = []
    for q in QUANTILES:
        target = q * count
        m = int(np.ceil(target))  # cumulative counts are integers: cum ≥ target ⇔ cum ≥ m
        if m > n:
            idx = np.full(d, N_BINS, dtype=np.intp)
        else:
            idx = srt[:, m - 1] if m >= 1 else np.zeros(d, dtype=np.intp)
        res = np.empty(d, dtype=np.float64)
        first, last = idx == 0, idx >= N_BINS
        res[first] = edges[first, 0]
        res[last] = edges[last, -1]
        mid = np.flatnonzero(~(first | last))
        k = idx[mid]
        at = base[mid] + k
        start = np.searchsorted(keys, at, side="left")
        before = (start - mid * n).astype(np.float64)
        in_bin = (np.searchsorted(keys, at, side="right") - start).astype(np.float64)
        lo, hi = edges[mid, k], edges[mid, k + 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            val = lo + ((target - before) / in_bin) * (hi - lo)
        res[mid] = np.where(in_bin == 0, lo, val)
        is_edge = first | last
        is_edge[mid] = in_bin == 0
        out.append((res, is_edge))
    return out


def _quantile_key(q: float) -> str:
    return f"q{int(q * 100):02d}"


def episode_stats(columns: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """LeRobot's per-episode statistics of every feature in ``columns`` (name → (n,) or (n, D)
    values): ``min``, ``max``, ``mean``, ``std`` (D,) in the promoted dtype (float32 stays
    float32, integers become float64), ``count`` (1,), and ``q01``…``q99`` (D,) float64 from
    5,000-bin histograms; shape (1,) for a 1-D feature. Same arithmetic as
    ``compute_stats.get_feature_stats(values, axis=0, keepdims=values.ndim == 1)`` (moments
    per feature; the histogram quantiles of all features of one dtype in one pass)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    groups: dict[np.dtype, list[tuple[str, np.ndarray]]] = {}
    for name, values in columns.items():
        values = np.asarray(values)
        n = values.shape[0]
        x = values.reshape(-1, 1) if values.ndim == 1 else values.reshape(n, -1)
        if n < 2:
            mean = np.mean(x, axis=0)
            st = {
                "min": np.min(x, axis=0),
                "max": np.max(x, axis=0),
                "mean": mean,
                "std": np.std(x, axis=0),
                "count": np.array([n]),
            }
            for q in QUANTILES:
                st[_quantile_key(q)] = mean.copy()
        else:
            x = x.astype(np.result_type(x.dtype, np.float32), copy=False)
            mean = np.mean(x, axis=0)
            mean_sq = np.mean(x**2, axis=0)
            # LeRobot's running update applied to its first batch (the batch mean is the same
            # number; kept so that a non-finite mean comes out as LeRobot's does).
            mean += (mean - mean) * (n / n)
            mean_sq += (mean_sq - mean_sq) * (n / n)
            st = {
                "min": np.min(x, axis=0),
                "max": np.max(x, axis=0),
                "mean": mean,
                "std": np.sqrt(np.maximum(0, mean_sq - mean**2)),
                "count": np.array([n]),
            }
            groups.setdefault(x.dtype, []).append((name, x))
        out[name] = st
    for members in groups.values():
        n = members[0][1].shape[0]
        x = np.concatenate([m for _, m in members], axis=1)
        lo = np.concatenate([out[name]["min"] for name, _ in members])
        hi = np.concatenate([out[name]["max"] for name, _ in members])
        edges = _edges(lo - 1e-10, hi + 1e-10)
        qs = _quantiles(_bins(x, edges), edges, n)
        at = 0
        for name, m in members:
            d = m.shape[1]
            for q, (v, is_edge) in zip(QUANTILES, qs, strict=True):
                part = v[at : at + d].copy()
                if is_edge[at : at + d].all():
                    part = part.astype(edges.dtype)  # exact: these are edge values
                out[name][_quantile_key(q)] = part
            at += d
    for name, values in columns.items():
        if np.ndim(values) == 1:
            out[name] = {k: v if k == "count" else v.reshape(1) for k, v in out[name].items()}
    return out


# ----------------------------------------------------------------------------- writer
class DatasetWriter:
    """Writes episodes of numeric frames into a LeRobot v3 dataset at ``root``.

    ``DatasetWriter.create(root, repo_id, fps, features, robot_type)`` starts a new dataset
    (``root`` must not exist); ``DatasetWriter.resume(root, repo_id)`` appends to one, in new
    data and episode files as LeRobot does. ``add_episode`` writes one episode; ``finalize``
    (idempotent) closes the files and writes the episode rows, ``info.json`` and
    ``stats.json``: until then the dataset on disk is incomplete."""

    def __init__(self, meta, features: dict) -> None:
        import pyarrow as pa
        from lerobot.datasets.feature_utils import get_hf_features_from_features

        self.meta = meta
        self.features = features
        self.schema: pa.Schema = get_hf_features_from_features(features).arrow_schema
        self._columns = list(self.schema.names)
        self._data_writer = None
        self._data_path: Path | None = None
        self._rows: list[dict] = []
        self._ep_stats: list[dict] = []
        self._finalized = False
        episodes = meta.episodes
        if episodes is not None and len(episodes) > 0:
            from lerobot.datasets.utils import update_chunk_file_indices

            last = episodes[-1]
            chunks = meta.chunks_size
            self._data_idx = update_chunk_file_indices(
                int(last["data/chunk_index"]), int(last["data/file_index"]), chunks
            )
            self._meta_idx = update_chunk_file_indices(
                int(last["meta/episodes/chunk_index"]),
                int(last["meta/episodes/file_index"]),
                chunks,
            )
            self._frame = int(last["dataset_to_index"])
        else:
            self._data_idx = (0, 0)
            self._meta_idx = (0, 0)
            self._frame = 0
        self._file_start_frame = self._frame  # first frame of the data file being written
        self._stats_base = meta.stats

    @classmethod
    def create(
        cls,
        root: Path,
        repo_id: str,
        fps: int,
        features: dict,
        robot_type: str | None = None,
        data_files_size_in_mb: int | None = None,
    ) -> DatasetWriter:
        """A new, empty dataset at ``root`` (created; it must not exist). A data file takes
        episodes until the next would pass ``data_files_size_in_mb`` (LeRobot's default when
        None)."""
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        if not supports(features):
            bad = sorted(k for k, ft in features.items() if ft.get("dtype") not in NUMERIC)
            raise ValueError(f"DatasetWriter writes numeric features only; not: {bad}")
        meta = LeRobotDatasetMetadata.create(
            repo_id,
            fps=fps,
            features=features,
            robot_type=robot_type,
            root=root,
            use_videos=False,
            data_files_size_in_mb=data_files_size_in_mb,
        )
        return cls(meta, meta.features)

    @classmethod
    def resume(cls, root: Path, repo_id: str) -> DatasetWriter:
        """The dataset at ``root``, to append episodes to."""
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(repo_id, root=root)
        if not supports(meta.features):
            raise ValueError(f"{root} has image or video features; DatasetWriter cannot add to it")
        return cls(meta, meta.features)

    @property
    def total_episodes(self) -> int:
        return int(self.meta.info.total_episodes)

    @property
    def total_frames(self) -> int:
        return int(self.meta.info.total_frames)

    # ------------------------------------------------------------------ one episode
    def _table(self, frames: Mapping[str, np.ndarray], n: int, index: int, task_index: int):
        import pyarrow as pa

        # LeRobot takes the statistics of the float64 timestamps and stores them as float32.
        auto = {
            "timestamp": np.arange(n) / self.meta.fps,
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, index, dtype=np.int64),
            "index": np.arange(self._frame, self._frame + n, dtype=np.int64),
            "task_index": np.full(n, task_index, dtype=np.int64),
        }
        arrays, columns = [], {}
        for name, field in zip(self._columns, self.schema, strict=True):
            ft = self.features[name]
            a = auto.get(name)
            if a is None:
                if name not in frames:
                    raise ValueError(f"the episode's frames lack the feature {name!r}")
                a = np.asarray(frames[name])
                want = (n, *ft["shape"])
                if a.dtype != np.dtype(ft["dtype"]) or a.shape != want:
                    raise ValueError(
                        f"{name}: got {a.dtype} {a.shape}, the dataset needs {ft['dtype']} {want}"
                    )
            columns[name] = a
            if a.dtype != np.dtype(ft["dtype"]):
                a = a.astype(ft["dtype"])
            if pa.types.is_fixed_size_list(field.type):
                flat = pa.array(np.ascontiguousarray(a).reshape(-1), type=field.type.value_type)
                arrays.append(pa.FixedSizeListArray.from_arrays(flat, field.type.list_size))
            else:
                arrays.append(pa.array(a.reshape(n), type=field.type))
        return pa.Table.from_arrays(arrays, schema=self.schema), columns

    def add_episode(self, frames: Mapping[str, np.ndarray], task: str) -> int:
        """Write one episode: ``frames`` maps every non-default feature to an (n, *shape)
        array of its dtype; ``task`` is the episode's task string. Returns its index."""
        import pyarrow.parquet as pq
        from lerobot.datasets.utils import update_chunk_file_indices

        if self._finalized:
            raise RuntimeError("DatasetWriter.add_episode after finalize()")
        extra = set(frames) - set(self.features)
        if extra:
            raise ValueError(f"frames have features the dataset lacks: {sorted(extra)}")
        counts = {np.shape(a)[0] for a in frames.values()}
        if len(counts) != 1 or 0 in counts:
            raise ValueError(f"every feature needs the same, non-zero number of frames: {counts}")
        (n,) = counts
        index = self.total_episodes
        self.meta.save_episode_tasks([task])
        task_index = self.meta.get_task_index(task)
        table, columns = self._table(frames, n, index, task_index)
        stats = episode_stats({name: columns[name] for name in self._columns})

        # LeRobot's rule: a new file when this episode would take the current one past the limit.
        if self._data_writer is not None:
            size_mb = os.path.getsize(self._data_path) / (1024**2)
            in_file = self._frame - self._file_start_frame
            per_frame = size_mb / in_file if in_file > 0 else 0.0
            if size_mb + per_frame * n >= self.meta.data_files_size_in_mb:
                self._data_writer.close()
                self._data_writer = None
                self._data_idx = update_chunk_file_indices(*self._data_idx, self.meta.chunks_size)
                self._file_start_frame = self._frame
        if self._data_writer is None:
            chunk, file = self._data_idx
            self._data_path = self.meta.root / self.meta.data_path.format(
                chunk_index=chunk, file_index=file
            )
            self._data_path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(
                self._data_path,
                schema=self.schema,
                compression="snappy",
                use_dictionary=[c for c in DICTIONARY_COLUMNS if c in self._columns],
            )
        self._data_writer.write_table(table)

        row = {
            "episode_index": index,
            "tasks": [task],
            "length": n,
            "data/chunk_index": self._data_idx[0],
            "data/file_index": self._data_idx[1],
            "dataset_from_index": self._frame,
            "dataset_to_index": self._frame + n,
        }
        for name, st in stats.items():
            for key, v in st.items():
                row[f"stats/{name}/{key}"] = v.tolist()
        row["meta/episodes/chunk_index"] = self._meta_idx[0]
        row["meta/episodes/file_index"] = self._meta_idx[1]
        self._rows.append(row)
        self._ep_stats.append(stats)
        self._frame += n
        info = self.meta.info
        info.total_episodes += 1
        info.total_frames += n
        info.total_tasks = len(self.meta.tasks)
        info.splits = {"train": f"0:{info.total_episodes}"}
        return index

    # ------------------------------------------------------------------ the end
    def finalize(self) -> None:
        """Close the data file; write the episode rows, ``info.json`` and ``stats.json``."""
        if self._finalized:
            return
        self._finalized = True
        if self._data_writer is not None:
            self._data_writer.close()
            self._data_writer = None
        if not self._rows:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq
        from lerobot.datasets.compute_stats import aggregate_stats
        from lerobot.datasets.io_utils import write_info, write_stats
        from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

        columns = {k: [r[k] for r in self._rows] for k in self._rows[0]}
        chunk, file = self._meta_idx
        path = self.meta.root / DEFAULT_EPISODES_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pydict(columns)
        pq.write_table(table, path, compression="snappy", use_dictionary=["tasks"])
        base = [self._stats_base] if self._stats_base is not None else []
        write_info(self.meta.info, self.meta.root)
        write_stats(aggregate_stats(base + self._ep_stats), self.meta.root)

"""Checks of an existing LeRobot v3 dataset before ``convert-sessions --append`` writes to it
(docs/design.md § Hardening): every parquet footer reads, the episode, frame and task counts
agree with ``meta/info.json``, and every data and video file the episodes name is there. Only
footers and the small episodes table are read, so a large dataset is checked in about a second.
"""

from __future__ import annotations

from pathlib import Path

from conversions.errors import ConversionError
from teleop_data.fileio import FileProblem, read_json

TODO = "rebuild it with --overwrite from its recordings, or choose another --root"


def _rows(path: Path, root: Path) -> int:
    """Rows of the parquet file ``path`` from its footer; ConversionError for a damaged one."""
    import pyarrow.parquet as pq

    try:
        return pq.ParquetFile(path).metadata.num_rows
    except Exception as e:  # ArrowInvalid (no magic bytes, a cut footer), OSError
        reason = " ".join(str(e).split())[:200]
        raise ConversionError(
            f"{path}: not a readable parquet file ({reason}); the dataset at {root} is damaged: "
            f"{TODO}"
        ) from None


def _damaged(root: Path, what: str) -> ConversionError:
    return ConversionError(f"the dataset at {root} is damaged: {what}; {TODO}")


def verify_existing(root: Path) -> None:
    """:func:`verify_dataset` of the dataset at ``root`` when there is one (its
    ``meta/info.json`` read here): what ``convert-sessions --append`` runs first, before
    LeRobot is even imported."""
    if not (root / "meta" / "info.json").is_file():
        return
    try:
        info = read_json(root / "meta" / "info.json", TODO)
    except FileProblem as e:
        raise ConversionError(str(e)) from None
    verify_dataset(root, info)


def verify_dataset(root: Path, info: dict) -> None:
    """Check the dataset at ``root`` (``info``: its ``meta/info.json``) as the module says;
    ConversionError naming the first damaged file or count."""
    data = sorted((root / "data").rglob("*.parquet"))
    episodes = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    tasks = root / "meta" / "tasks.parquet"
    if not tasks.is_file():
        raise _damaged(root, f"{tasks} is missing")
    counts = {
        "total_frames": sum(_rows(p, root) for p in data),
        "total_episodes": sum(_rows(p, root) for p in episodes),
        "total_tasks": _rows(tasks, root),
    }
    for key, n in counts.items():
        if int(info.get(key, -1)) != n:
            raise _damaged(root, f"meta/info.json says {key} {info.get(key)}, its files hold {n}")
    if not episodes:
        return
    table = _episode_columns(episodes)
    if table.get("episode_index") != list(range(counts["total_episodes"])):
        raise _damaged(root, f"the episode indices in {root / 'meta' / 'episodes'} are not 0…n-1")
    for path in _named_files(root, info, table):
        if not path.is_file():
            raise _damaged(root, f"{path}, named by meta/episodes, is missing")


def _episode_columns(files: list[Path]) -> dict[str, list]:
    """The index columns (episode, data and video files) of the episodes tables, joined."""
    import pyarrow.parquet as pq

    out: dict[str, list] = {}
    for path in files:
        f = pq.ParquetFile(path)
        names = [
            n
            for n in f.schema_arrow.names
            if n == "episode_index" or n.endswith(("/chunk_index", "/file_index"))
        ]
        names = [n for n in names if not n.startswith("meta/")]
        for k, v in f.read(columns=names).to_pydict().items():
            out.setdefault(k, []).extend(v)
    return out


def _named_files(root: Path, info: dict, table: dict) -> list[Path]:
    """The data and video files the episodes table names (each once, in order)."""
    out: dict[Path, None] = {}
    n = len(table.get("episode_index", []))
    for i in range(n):
        if "data/chunk_index" in table:
            rel = info["data_path"].format(
                chunk_index=table["data/chunk_index"][i], file_index=table["data/file_index"][i]
            )
            out[root / rel] = None
        for key, ft in (info.get("features") or {}).items():
            if ft.get("dtype") == "video" and info.get("video_path"):
                rel = info["video_path"].format(
                    video_key=key,
                    chunk_index=table[f"videos/{key}/chunk_index"][i],
                    file_index=table[f"videos/{key}/file_index"][i],
                )
                out[root / rel] = None
    return list(out)

"""``manifest.json``: one entry per episode file in an output folder.

The converter reads it to choose episodes (``outcome == "save"``, not discarded); the files stay
the source of truth: every field also sits in the file's own metadata, so a lost or damaged
manifest is rebuilt from the ``.mcap`` files (:meth:`Manifest.rebuild`).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from recorders.episode_entry import EpisodeEntry
from recorders.reading import entry_from_file
from recorders.storage import EPISODE_PREFIX, atomic_write_json, episode_index

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "g1-teleop-manifest/1"


@dataclass
class Manifest:
    """The manifest of one output folder."""

    folder: Path
    episodes: list[EpisodeEntry] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def path(self) -> Path:
        return self.folder / MANIFEST_NAME

    @staticmethod
    def load(folder: Path) -> Manifest:
        """Read ``folder/manifest.json``; a missing one is empty, a damaged one is set aside
        (``manifest.json.damaged-<time>``) and rebuilt from the episode files."""
        folder = Path(folder)
        path = folder / MANIFEST_NAME
        if not path.exists():
            return Manifest(folder)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if data.get("format") != MANIFEST_FORMAT:
                raise ValueError(f"unknown manifest format {data.get('format')!r}")
            return Manifest(folder, [EpisodeEntry.from_dict(e) for e in data["episodes"]])
        except (ValueError, KeyError, TypeError) as e:
            aside = path.with_name(f"{MANIFEST_NAME}.damaged-{int(time.time())}")
            path.rename(aside)
            m = Manifest.rebuild(folder)
            m.notes.append(f"{path.name} was unreadable ({e}); kept as {aside.name}, rebuilt")
            m.save()
            return m

    @staticmethod
    def rebuild(folder: Path) -> Manifest:
        """A manifest made from the metadata of every finished ``episode_*.mcap`` in ``folder``."""
        m = Manifest(Path(folder))
        for p in sorted(Path(folder).glob(f"{EPISODE_PREFIX}*.mcap")):
            try:
                m.upsert(entry_from_file(p))
            except Exception as e:  # one unreadable file must not hide the others
                m.notes.append(f"{p.name}: not added ({e})")
        return m

    def reconcile(self) -> list[str]:
        """Repair the manifest from the folder (the caller holds the folder's lock): remove the
        temporary files of a save that was cut off (``.manifest.json.*``), and add an entry,
        from the file's own metadata, for every finished episode file the manifest lacks (a
        kill between the temporary file's fsync and its rename loses the last one). Saves when
        anything changed; returns one note per repair (also kept in :attr:`notes`)."""
        notes = []
        for tmp in sorted(self.folder.glob(f".{MANIFEST_NAME}.*")):
            try:
                tmp.unlink()
            except OSError:
                continue
            notes.append(f"removed {tmp.name}, left by a save that was cut off")
        listed = {e.file for e in self.episodes}
        added = []
        for p in sorted(self.folder.glob(f"{EPISODE_PREFIX}*.mcap")):
            if p.name in listed:
                continue
            try:
                self.upsert(entry_from_file(p))
            except Exception as e:  # one unreadable file must not hide the others
                notes.append(f"{p.name}: missing from {MANIFEST_NAME} and unreadable ({e})")
                continue
            added.append(p.name)
        if added:
            notes.append(
                f"added {', '.join(added)} to {MANIFEST_NAME} from the files' own metadata"
            )
            self.save()
        self.notes += notes
        return notes

    def upsert(self, entry: EpisodeEntry) -> None:
        """Add ``entry`` or replace the one for the same file."""
        for i, e in enumerate(self.episodes):
            if e.file == entry.file:
                self.episodes[i] = entry
                return
        self.episodes.append(entry)
        self.episodes.sort(key=lambda e: e.index)

    def next_index(self) -> int:
        """One past the highest episode index in the manifest or among the folder's files."""
        used = [e.index for e in self.episodes]
        used += [
            i
            for p in self.folder.glob(f"{EPISODE_PREFIX}*")
            if (i := episode_index(p.name)) is not None
        ]
        return max(used, default=-1) + 1

    def save(self) -> None:
        """Atomically rewrite the manifest (temporary file, fsync, rename)."""
        atomic_write_json(
            self.path,
            {"format": MANIFEST_FORMAT, "episodes": [asdict(e) for e in self.episodes]},
        )

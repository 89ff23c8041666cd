"""The conversion's progress bar: on a terminal only, and honest about where the time goes.

Most of a small conversion's wall time is not the episodes: importing LeRobot (torch,
torchvision, datasets: ~15 s here, more on a loaded machine) and finalizing the dataset
(statistics, parquet files). The bar therefore names its phase ("loading LeRobot",
"converting", "finalizing"), counts episode files, shows the current file and how many dataset
episodes were added, and stays on screen when done. Messages printed meanwhile go above it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm


class Progress:
    """A tqdm bar over ``total`` episode files when ``enabled`` (else every call is a no-op).
    ``say`` is wrapped by :meth:`wrap` so that messages do not tear the bar."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.enabled = enabled
        self._bar = None
        if enabled:
            self._bar = tqdm(
                total=total,
                desc="loading LeRobot",
                unit="file",
                leave=True,
                file=sys.stderr,
                dynamic_ncols=True,
            )

    def phase(self, name: str, restart_clock: bool = False) -> None:
        """Show the phase ``name`` (e.g. "converting") at once; ``restart_clock`` starts the
        elapsed time and rate afresh (after the import, so s/file means the files)."""
        if self._bar is not None:
            if restart_clock:
                self._bar.reset(total=self._bar.total)
            self._bar.set_description_str(name, refresh=True)

    def done_file(self, path: Path, added: int) -> None:
        """One episode file handled; ``added`` dataset episodes so far."""
        if self._bar is not None:
            self._bar.set_postfix_str(f"{path.name}, {added} added", refresh=False)
            self._bar.update(1)

    def wrap(self, say: Callable[[str], None]) -> Callable[[str], None]:
        """``say``, printing above the bar while it is shown."""
        if self._bar is None:
            return say

        def write(msg: str) -> None:
            with tqdm.external_write_mode(file=sys.stderr):
                say(msg)

        return write

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

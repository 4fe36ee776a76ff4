"""The conversion's progress bar, fed by the staging folder: it counts the episodes the done
markers and progress counters report, so it works for any runner whose workers share the disk."""

from __future__ import annotations

import threading

from oxe_pipeline.convert.staging import MARKER_SUFFIX, PROGRESS_SUFFIX
from oxe_pipeline.core import files
from oxe_pipeline.core.errors import StorageError


class StagingProgress:
    """A tqdm bar of ``total`` episodes (``already`` of them done before this run), refreshed
    every half second (two on an object store) from ``staging_dir`` while the block runs; does nothing unless ``enabled``."""

    def __init__(self, staging_dir: str, total: int, already: int, enabled: bool, label: str):
        self.staging_dir = staging_dir
        self.total = total
        self.already = already
        self.enabled = enabled
        self.label = label
        self._stop = threading.Event()
        self._thread = None
        self._bar = None
        self._done: dict[str, int] = {}
        # listing an object store is a request: refresh less often there
        self._interval = 2.0 if files.is_url(staging_dir) else 0.5

    def _count(self) -> int:
        n = 0
        for name in files.listdir(self.staging_dir):
            path = files.join(self.staging_dir, name)
            try:
                if name.endswith(MARKER_SUFFIX):
                    if name not in self._done:  # a marker never changes: read it once
                        self._done[name] = files.read_json(path)["episodes_read"]
                    n += self._done[name]
                elif name.endswith(PROGRESS_SUFFIX):
                    n += int(files.read_bytes(path) or 0)
            except (OSError, ValueError, KeyError, StorageError):
                continue
        return n

    def __enter__(self) -> StagingProgress:
        if self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self.already,
                desc=self.label,
                unit="ep",
                dynamic_ncols=True,
            )
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            self._update()

    def _update(self) -> None:
        n = min(self._count(), self.total)
        self._bar.n = n
        self._bar.refresh()

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._stop.set()
            self._thread.join()
            self._update()
            self._bar.close()

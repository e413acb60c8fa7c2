"""The recorder's journal: the bulky per-step data of a run, appended to disk as JSON lines while it runs.

A run's sub-step paths (``SUBSTEPS`` points per robot and step) and the
nominal states each control tracked are what grows with agents x steps; the
:class:`deploy.record.Recorder` keeps them here instead of in memory and reads
them back once, when it builds the record.  One line per entry, e.g.::

    {"path": "2", "step": 7, "points": [[x, y], ...]}          # the sub-steps that led to step 7
    {"nominal": "2", "step": 6, "states": [[...], [...]]}       # the plan's states 6, 7 tracked at step 6

Zenoh callbacks only put entries on a queue; a writer thread appends them (a
callback never waits for the disk).  Floats are written with ``repr``, so what
is read back is bit for bit what arrived.  Without a path the journal is an
anonymous temporary file (unit tests, in-memory runs).
"""
from __future__ import annotations

import json
import queue
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: the file name of the journal in a run folder
JOURNAL_FILE = "journal.jsonl"


class Journal:
    """Append-only JSON lines; :meth:`append` from any thread, :meth:`entries` reads everything back."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        # both closed by close(): the journal lives as long as its recorder
        self._file: IO[str] = (open(path, "w+", encoding="utf-8") if path is not None  # noqa: SIM115
                               else tempfile.TemporaryFile("w+", encoding="utf-8"))  # noqa: SIM115
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._lock = threading.Lock()  # the writer's appends against a reader's seek
        self._writer = threading.Thread(target=self._write, name="recorder-journal", daemon=True)
        self._writer.start()

    def append(self, entry: dict[str, Any]) -> None:
        """Queue one entry (plain JSON data) for the writer."""
        self._queue.put(entry)

    def _write(self) -> None:
        while (entry := self._queue.get()) is not None:
            with self._lock:
                self._file.write(json.dumps(entry, separators=(",", ":")) + "\n")
                if self._queue.empty():
                    self._file.flush()  # a recorder that dies leaves what it had on disk
            self._queue.task_done()
        self._queue.task_done()

    def entries(self) -> Iterator[dict[str, Any]]:
        """Every entry appended so far, in order (waits until the writer has written them)."""
        self._queue.join()
        with self._lock:
            self._file.flush()
            self._file.seek(0)
            lines = self._file.readlines()
            self._file.seek(0, 2)
        for line in lines:
            yield json.loads(line)

    def close(self) -> None:
        """Write what is queued, stop the writer, close the file (the file at ``path`` stays)."""
        if self._writer.is_alive():
            self._queue.put(None)
            self._writer.join()
        self._file.close()

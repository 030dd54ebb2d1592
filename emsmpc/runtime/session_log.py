"""The session log, written as the session goes: JSON lines, one record per step.

Line 1 is the header (``"type": "header"``: format version, problem, controller,
joint and group names, dt, range of motion, recruitment thresholds, device profile,
channels, source, stimulator, wall-clock start); then one ``"type": "step"`` record per
step (docs/runtime.md lists the fields); the last line, if the session ended normally,
is ``"type": "end"`` with the stop reason. Each line is handed to the operating system
when written (line buffering), so a crash or ``kill -9`` of the process loses at most
the line being written; the file is fsync'ed at least every ``fsync_every_s`` (1 s) of
wall time, so a power loss loses at most the last second. NaN and inf are written as
null (strict JSON). :func:`emsmpc.io.session_log.read_session_log` reads it back.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Version of the log format (the header's ``format``).
LOG_FORMAT = "emsmpc-session-log"
#: 2: the header carries ``hip_convention`` ("isb": ISB / OpenSim hip angles) and
#: ``locked`` (joint -> rad); version 1 logs predate the ISB hip angles.
LOG_VERSION = 2
LOG_NAME = "session.jsonl"


def _clean(value: Any) -> Any:
    """JSON-ready: numpy to lists and floats, NaN and inf to None."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


class SessionLogWriter:
    """Appends records to a JSON-lines file (module docstring).

    Args:
        path: the file (its folder is created; an existing file is replaced).
        fsync_every_s: s of wall time between fsyncs, > 0.
    """

    def __init__(self, path: str | Path, fsync_every_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", buffering=1, encoding="utf-8")
        self.fsync_every_s = float(fsync_every_s)
        self._last_sync = time.monotonic()
        self.records = 0

    def write(self, record: dict[str, Any]) -> None:
        """One record, one line; fsync when the last was more than fsync_every_s ago."""
        self._f.write(json.dumps(_clean(record), allow_nan=False, separators=(",", ":")) + "\n")
        self.records += 1
        now = time.monotonic()
        if now - self._last_sync >= self.fsync_every_s:
            self.sync()
            self._last_sync = now

    def sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        if not self._f.closed:
            self.sync()
            self._f.close()


__all__ = ["LOG_FORMAT", "LOG_NAME", "LOG_VERSION", "SessionLogWriter"]

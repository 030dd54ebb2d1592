"""Progress on the terminal while a session runs: one line per ``every_s`` of session
time (time, tracking error per joint, stimulation per group in u and mA, misses)."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any, TextIO


class ProgressPrinter:
    """A :class:`~emsmpc.runtime.runner.Runner` ``progress`` callback.

    Args:
        joint_names, group_names: labels, in the order of q and u.
        duration_s: s, the planned session length (for "t / T").
        dt: s, the sample time (a record at t reports the time t + dt reached).
        every_s: s of session time between lines, > 0.
        stream: where to print (default stdout).
    """

    def __init__(self, joint_names: Sequence[str], group_names: Sequence[str],
                 duration_s: float, dt: float, every_s: float = 1.0,
                 stream: TextIO | None = None) -> None:
        self.joints, self.groups = tuple(joint_names), tuple(group_names)
        self.duration_s, self.every_s = float(duration_s), float(every_s)
        self.dt = float(dt)
        self.stream = stream or sys.stdout
        self._next = self.every_s
        self.lines = 0

    def __call__(self, rec: dict[str, Any]) -> None:
        t = float(rec["t"]) + self.dt
        if t + 1e-9 < self._next:
            return
        self._next = (math.floor(t / self.every_s + 1e-9) + 1) * self.every_s
        err = ", ".join(
            f"{j} {math.degrees(q - r):+5.1f}" for j, q, r in
            zip(self.joints, rec["q"], rec["q_ref"], strict=True))
        stim = ", ".join(f"{g} {u:.2f} ({c:.0f} mA)" for g, u, c in
                         zip(self.groups, rec["u"], rec["current_ma"], strict=True))
        phase = "" if rec.get("phase", "run") == "run" else f" {rec['phase']}ing to rest |"
        print(f"  t = {t:6.1f} / {self.duration_s:g} s |{phase} error (deg) {err} | {stim} | "
              f"{rec['status']} | misses {rec['misses']}", file=self.stream, flush=True)
        self.lines += 1


__all__ = ["ProgressPrinter"]

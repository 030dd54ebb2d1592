"""What sensing hands a controller: one time-stamped reading of the free joints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """What a controller receives: the time stamp t (s) of the reading, q (nq,) rad and
    qd (nq,) rad/s of the free joints. NaN entries mark an invalid reading (a sensor
    fault): controllers ramp their output down on it."""

    t: float
    q: np.ndarray
    qd: np.ndarray


__all__ = ["Measurement"]

"""What sensing hands a controller: one time-stamped reading of the free joints (and,
with EMG, the volitional activation of the stimulated groups)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """What a controller receives: the time stamp t (s) of the reading, q (nq,) rad and
    qd (nq,) rad/s of the free joints. NaN entries mark an invalid reading (a sensor
    fault): controllers ramp their output down on it.

    ``volitional`` (n_stim,), when an EMG path runs: the person's own activation of each
    stimulated group (in [0, 1], the model's ``stimulated`` order; NaN where unknown),
    which the controller's prediction adds to the stimulated one. ``evoked`` (n_stim,):
    the stimulated activation of each group as EMG's M-waves measure it (calibrated to
    activation; NaN where unknown), a measurement of the estimator's activation states.
    None: no EMG."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    volitional: np.ndarray | None = None
    evoked: np.ndarray | None = None


__all__ = ["Measurement"]

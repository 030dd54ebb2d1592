"""Make the EMG example: two channels of a seated knee extension, one stimulated.

    python examples/emg/make_recording.py      # from the repository root

4 s at 1000 Hz of emsmpc's synthetic EMG (``emsmpc.sim.emg_sensors``, seed 0, default
scales): ``vastus_lateralis`` (knee extensors, MVC envelope 0.5 mV) and
``biceps_femoris`` (knee flexors, 0.4 mV). The subject helps the extension: volitional
activation of the extensors 0.05 at rest rising smoothly to 0.25 between 1 and 2 s and
back by 3 s (:func:`volitional`); the flexors stay at 0.05. The extensors are
stimulated at 50 Hz from 0.5 to 3.5 s (``pulses.csv``) with an evoked activation of
0.3: each pulse puts an artefact of 100 times the MVC envelope and an M-wave on the
vastus lateralis. Samples are rounded to 0.01 uV (the file stays small). Writes
``recording.csv`` and ``pulses.csv`` beside this script; ``subject.toml`` (the [emg]
table) is written by hand.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from emsmpc.io.emg_files import write_emg_csv, write_pulses
from emsmpc.sensing.emg_artefacts import pulse_train
from emsmpc.sim.emg_sensors import SyntheticEmg, SyntheticEmgSettings

HERE = Path(__file__).resolve().parent
RATE_HZ = 1000.0
SECONDS = 4.0
CHANNELS = (("vastus_lateralis", "knee_extensors", 5e-4),
            ("biceps_femoris", "knee_flexors", 4e-4))
STIMULATED = (0.5, 3.5)  # s, pulses at 50 Hz on the knee extensors
EVOKED = 0.3


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def volitional(t: np.ndarray) -> np.ndarray:
    """(K, 2) the volitional activation of the two channels at t (s)."""
    ext = 0.05 + 0.2 * _smoothstep(t - 1.0) * _smoothstep(3.0 - t)
    return np.column_stack([ext, np.full(t.size, 0.05)])


def main() -> None:
    t = np.arange(round(SECONDS * RATE_HZ)) / RATE_HZ
    pulses = {"knee_extensors": pulse_train(*STIMULATED, 50.0)}
    x = np.empty((t.size, len(CHANNELS)))
    for j, (_, group, mvc) in enumerate(CHANNELS):
        gen = SyntheticEmg([group], RATE_HZ, seed=j, settings=SyntheticEmgSettings(mvc=mvc))
        a_e = np.full((t.size, 1), EVOKED if group in pulses else 0.0)
        x[:, j] = gen.generate(t, volitional(t)[:, j:j + 1], a_e,
                               {g: p for g, p in pulses.items() if g == group})[:, 0]
    write_emg_csv(HERE / "recording.csv", t, [c[0] for c in CHANNELS], np.round(x, 8),
                  ["synthetic EMG (V) made by examples/emg/make_recording.py"])
    write_pulses(HERE / "pulses.csv", pulses)
    print(f"wrote {HERE / 'recording.csv'} and {HERE / 'pulses.csv'}")


if __name__ == "__main__":
    main()

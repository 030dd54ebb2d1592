"""``emsmpc emg`` on the shipped example and on bad input."""

from __future__ import annotations

import re
import runpy

import numpy as np
import pytest
from helpers import HAVE_MPL, PNG_MAGIC, ROOT, run_cli

EMG = ROOT / "examples" / "emg"


def _volitional(t: np.ndarray) -> np.ndarray:
    """The example script's volitional activation (run without writing a bytecode cache
    under examples/)."""
    return runpy.run_path(str(EMG / "make_recording.py"), run_name="make_emg")["volitional"](t)


def _table(path) -> dict[str, np.ndarray]:
    """A CSV file emsmpc wrote ('#' comment lines, a header, numbers), by column."""
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    names = lines[0].split(",")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    return {n: data[:, j] for j, n in enumerate(names)}


def test_emg_on_the_shipped_example_recovers_the_volitional_activity(tmp_path, capsys):
    """The example's vastus lateralis is stimulated at 50 Hz (artefacts 100 x its MVC
    envelope) while the subject helps; the volitional excitation comes out within 0.04
    RMS of the script's volitional activation on both channels (away from the ends)."""
    out = tmp_path / "emg"
    argv = ["emg", "--file", str(EMG / "recording.csv"), "--subject",
            str(EMG / "subject.toml"), "--pulses", str(EMG / "pulses.csv"), "--out", str(out)]
    assert run_cli(argv) == 0
    stdout = capsys.readouterr().out
    assert "pulses on knee_extensors: 150 (50 Hz)" in stdout
    assert (out / "summary.txt").read_text().strip() in stdout
    data = _table(out / "excitations.csv")
    t = data["time_s"]
    truth = _volitional(t)
    win = (t > 0.3) & (t < t[-1] - 0.3)
    for j, name in enumerate(("vastus_lateralis", "biceps_femoris")):
        err = data[name][win] - truth[win, j]
        assert np.sqrt(np.mean(err**2)) < 0.04, name
    assert data["vastus_lateralis_evoked"][(t > 1.0) & (t < 3.0)].mean() > 1.0
    act = _table(out / "activations.csv")
    assert set(act) >= {"time_s", "knee_extensors", "knee_flexors"}
    assert 0.2 < act["knee_extensors"].max() < 0.6  # a(0.25) = 0.31 with A = -1
    if HAVE_MPL:
        assert (out / "emg.png").read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize(("subject", "message"), [
    ('[emg.rf]\ngroup = "knee_extensors"\nmvc = 5e-4\n', r"has no channel rf"),
    ('[emg.vastus_lateralis]\ngroup = "knee_extensors"\nmvc = 0.0\n',
     r"emg.vastus_lateralis.mvc must be a finite number > 0"),
    ("", r"has no \[emg\] table"),
])
def test_emg_bad_input_is_a_one_line_error(tmp_path, capsys, subject, message):
    path = tmp_path / "s.toml"
    path.write_text('[subject]\nbody_mass_kg = 75.0\nheight_m = 1.75\nsex = "male"\n'
                    + subject)
    argv = ["emg", "--file", str(EMG / "recording.csv"), "--subject", str(path), "--out",
            str(tmp_path / "o")]
    assert run_cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("emsmpc emg: error:")
    assert re.search(message, err), err

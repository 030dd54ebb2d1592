"""EMG recordings (CSV, .sto, C3D), pulse files and the subject [emg] table: round
trips and one-line errors naming file, line and channel."""

from __future__ import annotations

import importlib.util
import re
import sys

import numpy as np
import pytest

from emsmpc.errors import ConfigError, SubjectError
from emsmpc.io.emg_files import (
    read_emg,
    read_pulses,
    write_emg_csv,
    write_emg_results,
    write_pulses,
)
from emsmpc.io.subject_files import load_subject, subject_from_mapping
from emsmpc.models import EmgChannel, Subject
from emsmpc.sensing import process_emg

FS = 1000.0


def _recording(n: int = 600):
    rng = np.random.default_rng(0)
    t = np.arange(n) / FS
    return t, 1e-4 * rng.standard_normal((n, 2))


def test_csv_round_trip(tmp_path):
    t, x = _recording()
    path = write_emg_csv(tmp_path / "r.csv", t, ["vl", "bf"], x, ["a note"])
    rec = read_emg(path)
    assert rec.labels == ("vl", "bf") and rec.fs_hz == pytest.approx(FS)
    np.testing.assert_array_equal(rec.samples, x)
    np.testing.assert_array_equal(rec.time, t)
    assert rec.lines[0] == 3  # comment, header, then the first sample
    chans = [EmgChannel("bf", "knee_flexors", 1e-4)]
    np.testing.assert_array_equal(rec.select(chans)[:, 0], x[:, 1])


def test_sto_is_read_with_the_opensim_reader(tmp_path):
    t, x = _recording()
    rows = "\n".join(f"{a:.17g}\t{b:.17g}\t{c:.17g}"
                     for a, b, c in zip(t, x[:, 0], x[:, 1], strict=True))
    path = tmp_path / "emg.sto"
    path.write_text(f"emg\nversion=1\nnRows={t.size}\nnColumns=3\ninDegrees=no\nendheader\n"
                    f"time\tvl\tbf\n{rows}\n")
    rec = read_emg(path)
    np.testing.assert_allclose(rec.samples, x)
    assert rec.lines[0] == 8


@pytest.mark.skipif(importlib.util.find_spec("ezc3d") is None, reason="ezc3d not installed")
def test_c3d_analog_channels(tmp_path):
    import ezc3d

    t, x = _recording()
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [FS]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ("vl", "bf")
    c["data"]["points"] = np.zeros((4, 0, t.size // 10))
    c["data"]["analogs"] = x.T[None, :, :]
    c.write(str(tmp_path / "emg.c3d"))
    rec = read_emg(tmp_path / "emg.c3d")
    assert rec.labels == ("vl", "bf") and rec.fs_hz == pytest.approx(FS)
    np.testing.assert_allclose(rec.samples, x, rtol=1e-6, atol=1e-12)  # stored as float32
    np.testing.assert_allclose(rec.time, t)


def test_c3d_without_ezc3d_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # import ezc3d -> ModuleNotFoundError
    path = tmp_path / "emg.c3d"
    path.write_bytes(b"")
    with pytest.raises(ConfigError, match=r"needs the optional package ezc3d: pip install "
                                          r"\"emsmpc\[c3d\]\""):
        read_emg(path)


HEAD = "time_s,vl,bf\n"


@pytest.mark.parametrize(("body", "message"), [
    (HEAD + "0,1,2\n0.001,nan,2\n", r"r.csv line 3, channel vl: the sample is nan"),
    (HEAD + "0,1,2\n0.001,1,2\n0.001,1,2\n", r"strictly increasing: 0.001 s at line 4"),
    (HEAD + "".join(f"{k * 0.004},1,2\n" for k in range(5)),
     r"r.csv is sampled at 250 Hz \(lines 2 to 6.*at least 500 Hz"),
    (HEAD + "0,1,2\n0.001,1,x\n", r"r.csv line 3, column bf: 'x' is not a number"),
    (HEAD + "0,1,2\n0.001,1,2\n0.002,1,2\n0.004,1,2\n",
     r"r.csv line 5: t = 0.004 s comes 2 ms after"),
    ("vl,bf\n1,2\n", r"needs exactly one time column"),
])
def test_bad_recordings_are_one_line_errors_naming_file_line_and_channel(
        tmp_path, body, message):
    path = tmp_path / "r.csv"
    path.write_text(body)
    with pytest.raises(ConfigError, match=message) as info:
        read_emg(path)
    assert "\n" not in str(info.value)


def test_unknown_channel_names_the_file_and_the_channels_it_has(tmp_path):
    t, x = _recording()
    rec = read_emg(write_emg_csv(tmp_path / "r.csv", t, ["vl", "bf"], x))
    with pytest.raises(ConfigError, match=re.escape(
            f"file {tmp_path / 'r.csv'} has no channel rf (named in the subject's [emg] "
            "table); its channels: vl, bf")):
        rec.select([EmgChannel("rf", "knee_extensors", 1.0)])


def test_pulse_files(tmp_path):
    path = write_pulses(tmp_path / "p.csv", {"knee_extensors": np.array([0.04, 0.02]),
                                             "knee_flexors": np.array([0.01])})
    got = read_pulses(path)
    np.testing.assert_array_equal(got["knee_extensors"], [0.02, 0.04])
    path.write_text("time_s,group\n0.1,knees\n")
    with pytest.raises(ConfigError, match=r"p.csv line 2, column group: 'knees' is not a"):
        read_pulses(path)


def test_results_files(tmp_path):
    t, x = _recording(2000)
    chans = [EmgChannel("vl", "knee_extensors", 1e-4), EmgChannel("bf", "knee_flexors", 1e-4)]
    res = process_emg(t, x, chans)
    exc, act = write_emg_results(tmp_path, res)
    header = next(ln for ln in exc.read_text().splitlines() if not ln.startswith("#"))
    assert header == "time_s,vl,bf,vl_evoked,bf_evoked"
    rows = np.loadtxt(act, delimiter=",", comments="#", skiprows=2)
    assert rows.shape == (res.activation.t.size, 1 + 2 + 2)
    np.testing.assert_allclose(rows[:, 1], res.group_activation[:, 0])


# -- the subject file's [emg] table ------------------------------------------------------

BASE = '[subject]\nbody_mass_kg = 75.0\nheight_m = 1.75\nsex = "male"\n'


def test_the_emg_table_is_read_in_file_order(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE + '[emg.vl]\ngroup = "knee_extensors"\nmvc = 5e-4\n'
                    '[emg."EMG 2"]\ngroup = "knee_flexors"\nmvc = 4e-4\n')
    s = load_subject(path)
    assert s.emg == (EmgChannel("vl", "knee_extensors", 5e-4),
                     EmgChannel("EMG 2", "knee_flexors", 4e-4))
    assert Subject().emg == ()


@pytest.mark.parametrize(("table", "message"), [
    ('[emg.vl]\ngroup = "knee_extensors"\nmvc = 0\n',
     r"emg.vl.mvc must be a finite number > 0 \(the recording's unit\), got 0 \(subject file"),
    ('[emg.vl]\ngroup = "knees"\nmvc = 1e-4\n', r"emg.vl.group must be one of hip_flexors"),
    ('[emg.vl]\ngroup = "knee_extensors"\n', r"emg.vl.mvc is missing \(required\)"),
    ('[emg.vl]\ngroup = "knee_extensors"\nmvc = 1e-4\ngain = 2\n',
     r"emg.vl.gain is not a known key; allowed: group, mvc"),
    ('[emg]\nvl = 3\n', r"emg.vl must be a table"),
])
def test_bad_emg_tables_name_the_key_and_the_file(tmp_path, table, message):
    path = tmp_path / "s.toml"
    path.write_text(BASE + table)
    with pytest.raises(SubjectError, match=message) as info:
        load_subject(path)
    assert str(path) in str(info.value)


def test_channels_are_unique():
    ch = EmgChannel("vl", "knee_extensors", 1e-4)
    with pytest.raises(SubjectError, match=r"emg.vl is given twice"):
        Subject(emg=(ch, ch))
    s = subject_from_mapping({"subject": {"body_mass_kg": 70.0, "height_m": 1.7,
                                          "sex": "female"},
                              "emg": {"vl": {"group": "knee_extensors", "mvc": 1e-4}}})
    assert s.emg == (ch,)

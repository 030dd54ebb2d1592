"""EmgActivation.update: the estimator's view (per-group activation, invalid blocks)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models import EmgChannel
from emsmpc.sensing import EmgActivation, activation_shape, process_emg
from emsmpc.sim.emg_sensors import SyntheticEmg

FS = 1000.0
CHANNELS = [
    EmgChannel("vl", "knee_extensors", 5e-4),
    EmgChannel("rf", "knee_extensors", 5e-4),
    EmgChannel("bf", "knee_flexors", 5e-4),
]


def _recording(seconds: float = 4.0):
    t = np.arange(int(seconds * FS)) / FS
    a = np.column_stack([np.full(t.size, 0.3), np.full(t.size, 0.1)])
    x = SyntheticEmg(["knee_extensors", "knee_flexors"], FS, seed=2).generate(t, a)
    # two channels on the extensors (the same muscle, independent noise), one flexor
    x2 = SyntheticEmg(["knee_extensors"], FS, seed=5).generate(t, a[:, :1])
    return t, np.column_stack([x[:, 0], x2[:, 0], x[:, 1]])


def test_update_gives_the_activation_per_group_at_50_hz():
    t, x = _recording()
    emg = EmgActivation(CHANNELS, FS)
    assert emg.groups == ("knee_flexors", "knee_extensors")  # the canonical group order
    est = None
    for k in range(0, t.size, 20):  # the controller's 50 Hz: 20 samples per call
        est = emg.update(t[k + 19], x[k:k + 20])
    assert est.valid and est.fault == ""
    # a = (exp(A u) - 1) / (exp(A) - 1) of the excitation (A = -1): 0.41 and 0.15.
    assert est.group("knee_extensors") == pytest.approx(activation_shape(0.3, -1.0), abs=0.05)
    assert est.group("knee_flexors") == pytest.approx(activation_shape(0.1, -1.0), abs=0.03)
    assert est.t == pytest.approx(t[-1] + 0.015, abs=0.011)  # latest grid time + delay
    with pytest.raises(ConfigError, match="no EMG channel records 'hip_flexors'"):
        est.group("hip_flexors")


def test_offline_group_activation_is_the_mean_of_its_channels():
    t, x = _recording(2.0)
    res = process_emg(t, x, CHANNELS)
    assert res.groups == ("knee_flexors", "knee_extensors")
    np.testing.assert_allclose(res.group_activation[:, 1], res.activation.a[:, :2].mean(1))
    np.testing.assert_allclose(res.group_activation[:, 0], res.activation.a[:, 2])


def test_a_bad_block_gives_an_invalid_estimate_and_is_not_used():
    t, x = _recording(1.0)
    good = EmgActivation(CHANNELS, FS)
    bad = EmgActivation(CHANNELS, FS)
    good.update(t[:500], x[:500])
    bad.update(t[:500], x[:500])
    nan_block = x[500:520].copy()
    nan_block[3, 2] = np.nan
    est = bad.update(t[500:520], nan_block)
    assert not est.valid and math.isnan(est.activation[0])
    assert "channel bf is nan" in est.fault
    stale = bad.update(t[400:420], x[400:420])
    assert not stale.valid and "not increasing" in stale.fault
    # The refused blocks left no trace: the next good block gives the same as without.
    a = good.update(t[500:], x[500:])
    b = bad.update(t[500:], x[500:])
    np.testing.assert_allclose(a.activation, b.activation, rtol=1e-12)


def test_bad_arguments_name_what_is_wrong():
    with pytest.raises(ConfigError, match=r"fs_hz must be a finite number >= 500 Hz"):
        EmgActivation(CHANNELS, 250.0)
    with pytest.raises(ConfigError, match=r"channels must be distinct, got \['vl'\] twice"):
        EmgActivation([CHANNELS[0], CHANNELS[0]], FS)
    emg = EmgActivation(CHANNELS, FS)
    with pytest.raises(ConfigError, match=r"samples must have shape \(n, 3\)"):
        emg.process(0.0, np.zeros((4, 2)))
    with pytest.raises(ConfigError, match=r"'knee' is not a muscle group"):
        emg.add_pulses({"knee": [0.1]})

"""The synthetic EMG generator: seeded, scaled to the MVC, artefacts at the pulses."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models import EmgChannel
from emsmpc.sensing import process_emg, pulse_train
from emsmpc.sim import SyntheticEmg, SyntheticEmgSettings

FS = 2000.0


def test_seeded_and_scaled_so_the_excitation_is_the_activation():
    t = np.arange(int(4 * FS)) / FS
    a = np.column_stack([np.full(t.size, 0.4), np.full(t.size, 0.1)])
    groups = ["knee_extensors", "knee_flexors"]
    x = SyntheticEmg(groups, FS, seed=7).generate(t, a)
    np.testing.assert_array_equal(x, SyntheticEmg(groups, FS, seed=7).generate(t, a))
    assert not np.allclose(x, SyntheticEmg(groups, FS, seed=8).generate(t, a))
    chans = [EmgChannel(g, g, 5e-4) for g in groups]
    e = process_emg(t, x, chans).excitation
    win = (t > 0.5) & (t < 3.5)
    # The pipeline reads the activation within 3 % (the 30 Hz high-pass takes ~1 %).
    np.testing.assert_allclose(e[win].mean(0), [0.4, 0.1], rtol=0.03)


def test_pulses_put_artefacts_and_m_waves_on_the_stimulated_channel_only():
    s = SyntheticEmgSettings(noise_rms=0.0)
    t = np.arange(int(0.2 * FS)) / FS
    pulses = pulse_train(0.0, 0.2, 50.0)
    gen = SyntheticEmg(["knee_extensors", "knee_flexors"], FS, 0, s)
    a_e = np.column_stack([np.full(t.size, 0.5), np.full(t.size, 0.5)])
    x = gen.generate(t, None, a_e, {"knee_extensors": pulses})
    assert np.all(x[:, 1] == 0)
    k = np.searchsorted(t, pulses)
    np.testing.assert_allclose(x[k, 0], s.artefact_scale * s.mvc, rtol=1e-4)  # + M-wave onset
    # The M-wave's first phase peaks at the latency with 0.5 x mwave_scale x mvc.
    lat = k + round(s.mwave_latency_s * FS)
    # Zero evoked activation: the artefact alone, the M-wave gone.
    y = gen.generate(t, None, None, {"knee_extensors": pulses})
    np.testing.assert_allclose(x[lat, 0] - y[lat, 0], 0.5 * s.mwave_scale * s.mvc, rtol=1e-6)
    tail = s.artefact_scale * s.mvc * np.exp(-s.mwave_latency_s / s.artefact_tau_s)
    assert y[lat[0], 0] == pytest.approx(tail, rel=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(ConfigError, match="'thigh' is not a muscle group"):
        SyntheticEmg(["thigh"], FS)
    with pytest.raises(ConfigError, match=r"fs_hz must be a finite number >= 500 Hz"):
        SyntheticEmg(["knee_flexors"], 200.0)
    gen = SyntheticEmg(["knee_flexors"], FS)
    t = np.arange(100) / FS
    with pytest.raises(ConfigError, match=r"a_volitional must be finite activations in \[0, 1\]"):
        gen.generate(t, np.full((100, 1), 1.5))
    with pytest.raises(ConfigError, match="pulse_times: 'knee_extensors' has no channel"):
        gen.generate(t, None, None, {"knee_extensors": [0.0]})

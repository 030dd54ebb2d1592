"""Volitional EMG under stimulation: blanking and pulse-interval templates recover the
volitional excitation under pulses at 50 Hz with artefacts 100 times the EMG."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models import EmgChannel
from emsmpc.sensing.emg import EmgActivation, EmgSettings, process_emg
from emsmpc.sensing.emg_artefacts import (
    ArtefactSettings,
    PulseArtefactFilter,
    pulse_train,
    pulses_from_commands,
)
from emsmpc.sim.emg_sensors import SyntheticEmg, SyntheticEmgSettings

FS = 2000.0
T = 8.0
GROUP = "knee_extensors"
MVC = 5e-4
CHANNELS = [EmgChannel("vastus_lateralis", GROUP, MVC)]


def stimulated_recording(seed: int, evoked_hz: float = 1.0):
    """(t, x, a_vol, pulses): volitional activation 0.2 +- 0.1 (0.5 Hz); pulses at 50 Hz
    with artefacts of 100 x the MVC envelope (400 x the volitional EMG's RMS at 0.2) and
    M-waves of 10 x the MVC envelope x an evoked activation 0.3 +- 0.2 at ``evoked_hz``."""
    t = np.arange(int(T * FS)) / FS
    a_v = 0.2 + 0.1 * np.sin(2 * np.pi * 0.5 * t)
    a_e = 0.3 + 0.2 * np.sin(2 * np.pi * evoked_hz * t)
    pulses = pulse_train(0.0, T, 50.0)
    gen = SyntheticEmg([GROUP], FS, seed, SyntheticEmgSettings(mvc=MVC))
    x = gen.generate(t, a_v[:, None], a_e[:, None], {GROUP: pulses})
    return t, x, a_v, pulses


def _rms(e, a, t):
    win = (t > 1.0) & (t < T - 1.0)
    return float(np.sqrt(np.mean((e - a)[win] ** 2)))


@pytest.mark.parametrize("seed", [0, 1])
def test_blanking_and_templates_recover_the_volitional_excitation(seed):
    """Stated bound: RMS error of the volitional excitation 0.035 (3.5 % of MVC; the
    same pipeline on the artefact-free EMG gives 0.018-0.020; with the defaults under
    stimulation 0.020-0.028 measured); without the artefact stage the error is 0.80."""
    t, x, a_v, pulses = stimulated_recording(seed)
    artefact = np.max(np.abs(x)) / (a_v.mean() * MVC * np.sqrt(np.pi / 2))
    assert artefact > 100  # the artefact is over 100 times the EMG's RMS
    res = process_emg(t, x, CHANNELS, pulses={GROUP: pulses})
    assert _rms(res.excitation[:, 0], a_v, t) < 0.035
    raw = process_emg(t, x, CHANNELS)  # pulses ignored: nothing removed
    assert _rms(raw.excitation[:, 0], a_v, t) > 0.5
    # Blanking alone (no template) over the default 3 ms window is far off too.
    blank_only = EmgSettings(artefacts=ArtefactSettings(template_pulses=0))
    assert _rms(process_emg(t, x, CHANNELS, blank_only, {GROUP: pulses}).excitation[:, 0],
                a_v, t) > 0.3
    # The evoked estimate is the M-wave's: large where the volitional one is small.
    assert np.mean(res.evoked_excitation[t > 1.0, 0]) > 1.0
    # The activation follows the volitional excitation (unit gain, 15 ms delay).
    a_grid = np.interp(res.activation.t - 0.015, t, a_v)
    win = (res.activation.t > 1.0) & (res.activation.t < T - 1.0)
    u_err = res.activation.u[win, 0] - a_grid[win]
    assert np.sqrt(np.mean(u_err**2)) < 0.04


def test_online_stimulated_stream_in_blocks_equals_sample_by_sample():
    t, x, _, pulses = stimulated_recording(0)
    n = int(0.6 * FS)
    t, x = t[:n], x[:n]
    one = EmgActivation(CHANNELS, FS)
    one.add_pulses({GROUP: pulses[pulses < t[-1]]})
    ref = [one.process(t[k:k + 1], x[k:k + 1]) for k in range(n)]
    blocks = EmgActivation(CHANNELS, FS)
    got = []
    for k in range(0, n, 40):  # one 50 Hz period per block, pulses announced per block
        p = pulses[(pulses >= t[k] - 1e-9) & (pulses < t[min(k + 40, n) - 1] + 1e-9)]
        got.append(blocks.process(t[k:k + 40], x[k:k + 40], {GROUP: p}))
    for key in ("cleaned", "mask", "evoked", "excitation", "evoked_excitation"):
        np.testing.assert_allclose(np.vstack([getattr(b, key) for b in got]),
                                   np.vstack([getattr(b, key) for b in ref]),
                                   rtol=1e-12, atol=1e-15, err_msg=key)
    np.testing.assert_allclose(np.vstack([b.group_activation for b in got]),
                               np.vstack([b.group_activation for b in ref]), rtol=1e-12)
    assert blocks.last.t == one.last.t


def test_template_subtraction_cancels_a_repeating_waveform_exactly():
    """A waveform repeated after every pulse (no volitional EMG) is removed from the
    second interval on: the residual is 0 outside the blank."""
    fs = 1000.0
    t = np.arange(200) / fs
    pulses = pulse_train(0.0, 0.2, 50.0)
    wave = np.exp(-((np.arange(20) - 8.0) / 2.0) ** 2)
    x = np.tile(wave, 10)
    f = PulseArtefactFilter(fs, ArtefactSettings(blank_s=0.002, template_pulses=3))
    f.add_pulses(pulses)
    out = f.process(t, x)
    assert np.max(np.abs(out.cleaned[20:])) < 1e-12
    np.testing.assert_allclose(out.evoked[20:], x[20:], atol=1e-12)
    assert np.all(out.mask[20:22] == 0) and np.all(out.mask[22:40] == 1)
    # The first interval has no template: blanked whole, held at the value before it.
    assert np.all(out.mask[:20] == 0) and np.all(out.cleaned[:20] == 0.0)
    assert f.pulses_seen == 10


def test_template_rescaling_keeps_the_noise_level():
    """White noise minus the mean of N earlier intervals has sqrt(1 + 1/N) times its
    RMS: the filter divides it back (within 3 % over 10 s)."""
    rng = np.random.default_rng(3)
    fs = 2000.0
    t = np.arange(int(10 * fs)) / fs
    x = rng.standard_normal(t.size)
    for n in (1, 4):
        f = PulseArtefactFilter(fs, ArtefactSettings(blank_s=0.0, template_pulses=n))
        f.add_pulses(pulse_train(0.0, 10.0, 50.0))
        out = f.process(t, x).cleaned[int(fs):]
        assert np.sqrt(np.mean(out**2)) == pytest.approx(1.0, rel=0.03)


def test_pulses_from_commands():
    t = np.arange(5) * 0.02
    u = np.array([[0.0, 0.3], [0.2, 0.3], [0.2, 0.0], [0.0, 0.0], [0.5, 0.1]])
    a, b = pulses_from_commands(t, u, 50.0)
    np.testing.assert_allclose(a, [0.02, 0.04, 0.08])
    np.testing.assert_allclose(b, [0.0, 0.02, 0.08])
    assert pulses_from_commands(t, u, 100.0)[0].size == 6


def test_late_pulses_and_bad_settings_are_errors():
    f = PulseArtefactFilter(1000.0)
    f.process(np.arange(10) / 1000.0, np.zeros(10))
    with pytest.raises(ConfigError, match=r"pulse at t = 0.005 s is before the last processed"):
        f.add_pulses([0.005])
    with pytest.raises(ConfigError, match=r"artefacts.blank_s must be a finite number in "
                                          r"\[0, 0.05\] s, got 0.1"):
        ArtefactSettings(blank_s=0.1)
    with pytest.raises(ConfigError, match=r"artefacts.template_pulses must be an integer"):
        ArtefactSettings(template_pulses=-1)

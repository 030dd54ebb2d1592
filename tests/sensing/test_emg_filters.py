"""The EMG linear envelope: it tracks an amplitude modulation; online == blocks ==
sample by sample; online agrees with offline once the causal lag is accounted for."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from emsmpc.errors import ConfigError
from emsmpc.sensing.emg_filters import (
    EnvelopeSettings,
    OnlineEnvelope,
    envelope_offline,
    lowpass_group_delay_s,
)

FS = 2000.0


def modulated_noise(seconds: float = 8.0, seed: int = 0, mvc: float = 1e-3):
    """(t, x, a): band-limited (50-400 Hz) Gaussian noise whose ideal rectified mean is
    a(t) * mvc, a = 0.2 + 0.1 sin(2 pi 0.5 t)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * FS)) / FS
    sos = signal.butter(4, (50.0, 400.0), "bandpass", fs=FS, output="sos")
    n = signal.sosfiltfilt(sos, rng.standard_normal(t.size))
    n /= np.sqrt(np.mean(n**2))
    a = 0.2 + 0.1 * np.sin(2 * np.pi * 0.5 * t)
    return t, a * mvc * np.sqrt(np.pi / 2) * n, a


def test_offline_envelope_tracks_the_modulation_within_0_03():
    """Stated bound: RMS error 0.03 (excitation units, 3 % of MVC) and bias 0.005 away
    from the ends; measured 0.018 to 0.020 over seeds. A wrong rectification scale
    (e.g. RMS instead of mean) or a wrong cut-off would break it."""
    for seed in (0, 1, 2):
        t, x, a = modulated_noise(seed=seed)
        e = envelope_offline(x, FS, mvc=1e-3)[:, 0]
        win = (t > 1.0) & (t < t[-1] - 1.0)
        err = e[win] - a[win]
        assert np.sqrt(np.mean(err**2)) < 0.03, seed
        assert abs(np.mean(err)) < 0.005, seed
        # It follows the modulation, not just its mean: correlation with a(t).
        assert np.corrcoef(e[win], a[win])[0, 1] > 0.9


def test_envelope_without_the_high_pass_drift_would_fail():
    """The 30 Hz high-pass matters: a 10 mV offset ruins the plain rectified mean, not
    the pipeline's envelope."""
    t, x, a = modulated_noise()
    e = envelope_offline(x + 1e-2, FS, mvc=1e-3)[:, 0]
    win = (t > 1.0) & (t < t[-1] - 1.0)
    assert np.sqrt(np.mean((e[win] - a[win]) ** 2)) < 0.03
    assert np.mean(np.abs(x + 1e-2)) / 1e-3 > 5


@pytest.mark.parametrize("block", [1, 7, 40, 333])
def test_online_blocks_equal_sample_by_sample(block):
    t, x, _ = modulated_noise(seconds=1.0)
    x2 = np.column_stack([x, 0.5 * x[::-1]])
    mask = np.ones_like(x2)
    mask[::17, 0] = 0.0  # some blanked samples too
    one = OnlineEnvelope(FS, 2, [1e-3, 2e-3])
    ref = np.vstack([one.process(x2[k:k + 1], mask[k:k + 1]) for k in range(t.size)])
    blocks = OnlineEnvelope(FS, 2, [1e-3, 2e-3])
    got = np.vstack([blocks.process(x2[k:k + block], mask[k:k + block])
                     for k in range(0, t.size, block)])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)
    whole = OnlineEnvelope(FS, 2, [1e-3, 2e-3]).process(x2, mask)
    np.testing.assert_allclose(whole, ref, rtol=1e-12, atol=1e-15)


def test_filter_states_survive_block_boundaries():
    """Restarting the filters at a block boundary (what a stateless implementation does)
    gives a different envelope after it; carrying them does not."""
    t, x, _ = modulated_noise(seconds=2.0)
    half = t.size // 2
    carried = OnlineEnvelope(FS, 1, 1e-3)
    a = np.vstack([carried.process(x[:half]), carried.process(x[half:])])
    whole = OnlineEnvelope(FS, 1, 1e-3).process(x)
    np.testing.assert_allclose(a, whole, rtol=1e-12, atol=1e-15)
    fresh = OnlineEnvelope(FS, 1, 1e-3)
    fresh.process(x[:half])
    fresh.reset()
    b = fresh.process(x[half:])
    assert np.max(np.abs(b[:200] - whole[half:half + 200])) > 0.05


def test_online_agrees_with_offline_after_the_lag():
    """After the transient (1 s), the causal envelope shifted back by the low-pass's group
    delay is within 0.02 RMS of the zero-phase one (measured 0.007); unshifted it lags."""
    t, x, a = modulated_noise(seconds=8.0)
    off = envelope_offline(x, FS, mvc=1e-3)[:, 0]
    on = OnlineEnvelope(FS, 1, 1e-3).process(x)[:, 0]
    lag = round(lowpass_group_delay_s(EnvelopeSettings(), FS) * FS)
    assert 0.03 < lag / FS < 0.05  # 6 Hz second-order Butterworth: ~37 ms
    win = slice(int(1.0 * FS), t.size - int(1.0 * FS))
    shifted = on[lag:][win]
    assert np.sqrt(np.mean((shifted - off[:-lag][win]) ** 2)) < 0.02
    assert abs(np.mean(on[win]) - np.mean(off[win])) < 0.005
    # The online envelope tracks a(t) too, one lag late.
    assert np.sqrt(np.mean((shifted - a[:-lag][win]) ** 2)) < 0.035


def test_masked_samples_do_not_count():
    """Normalised convolution: zeroing a third of the samples (mask 0) leaves the
    envelope's level, plain zeroing drops it by a third."""
    t, x, a = modulated_noise(seconds=4.0)
    mask = np.ones((t.size, 1))
    mask[(np.arange(t.size) % 40) < 13] = 0.0
    hidden = x[:, None] * mask
    win = (t > 1.0) & (t < 3.0)
    kept = envelope_offline(hidden, FS, 1e-3, mask=mask)[win, 0]
    dropped = envelope_offline(hidden, FS, 1e-3)[win, 0]
    assert abs(np.mean(kept) / np.mean(a[win]) - 1) < 0.05
    assert np.mean(dropped) / np.mean(a[win]) < 0.75


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"highpass_hz": 0.0}, r"envelope.highpass_hz must be a finite number > 0 Hz, got 0"),
    ({"lowpass_hz": 40.0}, r"envelope.lowpass_hz must be below envelope.highpass_hz"),
    ({"lowpass_order": 0}, r"envelope.lowpass_order must be an integer in \[1, 8\]"),
    ({"mask_floor": 0.0}, r"envelope.mask_floor must be a finite number in \(0, 1\]"),
])
def test_bad_envelope_settings_name_the_field(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        EnvelopeSettings(**kwargs)


def test_a_sampling_rate_below_500_hz_is_refused():
    with pytest.raises(ConfigError, match=r"fs_hz must be a finite number >= 500 Hz"):
        OnlineEnvelope(400.0, 1)
    with pytest.raises(ConfigError, match=r"mvc must be 2 finite numbers > 0"):
        OnlineEnvelope(FS, 2, [1.0, 0.0])

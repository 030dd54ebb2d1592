"""Comfort metrics (emsmpc.sim.comfort) on hand-made signals with known answers, and on a
real K1 closed loop: the metrics, the summary, the trace file."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.controllers.rti import RtiController
from emsmpc.io.closed_loop_files import read_trace_npz, trace_summary_text, write_trace
from emsmpc.models.muscle import DeviceProfile, charge_per_phase_uC
from emsmpc.ocp import problems
from emsmpc.sim.closed_loop import closed_loop
from emsmpc.sim.comfort import (
    antagonist_pairs,
    charge_per_minute_uc,
    co_contraction_index,
    pooled_co_contraction_index,
    threshold_switches,
)
from emsmpc.sim.scenario import ClosedLoopSettings

DT = 0.02  # s, 50 Hz samples
THR = 20.0 / 130.0


# ------------------------------------------------------------------ switches


@pytest.mark.parametrize("n", [1, 2, 7, 50])
def test_a_square_wave_crossing_n_times_gives_n_per_duration(n):
    K = 200  # 4 s
    # n + 1 runs alternating 0 and just the threshold (at-or-above counts as on)
    runs = np.array_split(np.arange(K), n + 1)
    u = np.zeros((K, 1))
    for k, run in enumerate(runs):
        u[run, 0] = THR if k % 2 else 0.0
    rate = threshold_switches(u, np.array([THR]), DT)
    assert rate.shape == (1,)
    assert rate[0] == pytest.approx(n / (K * DT), rel=1e-12)


def test_values_that_stay_on_one_side_of_the_threshold_never_switch():
    rng = np.random.default_rng(0)
    K = 150
    above = THR + rng.uniform(0.0, 1.0 - THR, K)
    below = rng.uniform(0.0, THR * (1 - 1e-9), K)
    u = np.column_stack([above, below, np.zeros(K), np.full(K, THR)])
    np.testing.assert_array_equal(threshold_switches(u, np.full(4, THR), DT), 0.0)


def test_switches_count_per_channel_and_by_each_channels_threshold():
    u = np.array([[0.0, 0.3], [0.2, 0.1], [0.0, 0.3], [0.2, 0.3]])  # 4 samples, 0.08 s
    rate = threshold_switches(u, np.array([0.1, 0.25]), DT)
    np.testing.assert_allclose(rate, [3 / 0.08, 2 / 0.08])
    # a higher threshold for the first channel: it never crosses
    np.testing.assert_allclose(threshold_switches(u, np.array([0.5, 0.25]), DT), [0, 25])
    # an unknown threshold gives NaN for that channel only
    r = threshold_switches(u, np.array([np.nan, 0.25]), DT)
    assert math.isnan(r[0]) and r[1] == 25


def test_switches_reject_mismatched_shapes():
    with pytest.raises(ValueError, match="channels"):
        threshold_switches(np.zeros((5, 2)), np.zeros(3), DT)
    with pytest.raises(ValueError, match="dt"):
        threshold_switches(np.zeros((5, 2)), np.zeros(2), 0.0)


# ------------------------------------------------------------------ co-contraction


def test_co_contraction_index_known_values():
    t = np.linspace(0.0, 2.0, 2001)
    a = 0.5 + 0.4 * np.sin(3 * t)
    assert co_contraction_index(a, a) == pytest.approx(1.0)
    on = (t < 1.0).astype(float)
    assert co_contraction_index(on, 1.0 - on) == 0.0  # disjoint
    assert co_contraction_index(np.zeros(10), np.zeros(10)) == 0.0
    # half overlap: two unit boxes of 4 samples sharing 2 -> 2 * 2 / (4 + 4) = 0.5
    a1 = np.array([1, 1, 1, 1, 0, 0], float)
    a2 = np.array([0, 0, 1, 1, 1, 1], float)
    assert co_contraction_index(a1, a2) == pytest.approx(0.5)
    # a constant 0.2 against a constant 0.6: 2 * 0.2 / 0.8 = 0.5
    assert co_contraction_index(np.full(7, 0.2), np.full(7, 0.6)) == pytest.approx(0.5)
    # one group silent: no co-contraction
    assert co_contraction_index(a, np.zeros_like(a)) == 0.0
    # integrator noise around zero (as the plant leaves an unstimulated group) is zero
    rng = np.random.default_rng(1)
    noise1, noise2 = 1e-28 * rng.normal(size=(2, 500))
    assert co_contraction_index(noise1, noise2) == 0.0
    assert co_contraction_index(a[:500], noise2) == 0.0


def test_the_pooled_index_weighs_pairs_by_their_activation():
    """Pair (0, 1) identical, area 2 x 0.5 x 100; pair (2, 3) disjoint, area 0.1 x 100:
    the per-pair indices 1 and 0 (mean 0.5), pooled 2 x 50 / (100 + 10) = 0.909."""
    a = np.zeros((100, 4))
    a[:, 0] = a[:, 1] = 0.5
    a[:50, 2] = a[50:, 3] = 0.1
    pairs = [("knee", 0, 1), ("hip", 2, 3)]
    assert pooled_co_contraction_index(a, pairs) == pytest.approx(100.0 / 110.0)
    assert pooled_co_contraction_index(a, pairs[1:]) == 0.0
    assert pooled_co_contraction_index(a, pairs[:1]) == pytest.approx(1.0)
    assert pooled_co_contraction_index(a, []) == 0.0


def test_antagonist_pairs_of_k1_and_l5():
    k1, l5 = problems.k1(), problems.l5()
    names = k1.model.stimulated
    pairs = antagonist_pairs(names)
    assert len(pairs) == 1
    joint, i, j = pairs[0]
    assert joint == "knee_flexion"
    assert names[i] == "knee_flexors" and names[j] == "knee_extensors"
    l5_pairs = antagonist_pairs(l5.model.stimulated)
    assert [p[0] for p in l5_pairs] == ["hip_flexion", "hip_abduction", "hip_rotation",
                                        "knee_flexion", "ankle_dorsiflexion"]
    got = {joint: (l5.model.stimulated[i], l5.model.stimulated[j]) for joint, i, j in l5_pairs}
    assert got["hip_flexion"] == ("hip_flexors", "hip_extensors")
    assert got["ankle_dorsiflexion"] == ("ankle_dorsiflexors", "ankle_plantarflexors")
    # a group without its antagonist is no pair
    assert antagonist_pairs(("knee_extensors", "hip_flexors")) == []


# ------------------------------------------------------------------ charge


@pytest.mark.parametrize("mode", ["current", "pulse_width"])
def test_constant_stimulation_for_a_minute_delivers_charge_per_phase_times_frequency(mode):
    dev = DeviceProfile(mode=mode, frequency_hz=30.0, current_ma=100.0, pulse_width_us=250.0)
    t = np.linspace(0.0, 60.0, 60001)  # 1 kHz
    u = np.zeros((t.size, 3))
    u[1:, 0] = 0.4  # row 0 only marks the start
    u[1:, 2] = 1.0
    q = charge_per_minute_uc(u, t, dev)
    per_phase = float(charge_per_phase_uC(0.4, dev))
    assert per_phase == pytest.approx(0.4 * 100.0 * 250.0 * 1e-3)  # 10 uC
    np.testing.assert_allclose(q, [per_phase * 30.0 * 60.0, 0.0, 25.0 * 30.0 * 60.0],
                               rtol=1e-12)
    np.testing.assert_allclose(charge_per_minute_uc(u, t, dev, phases=2), 2 * q, rtol=1e-12)


def test_charge_is_per_minute_and_follows_the_held_intervals():
    dev = DeviceProfile(frequency_hz=50.0)
    t = np.linspace(0.0, 2.0, 2001)
    u = np.zeros((t.size, 1))
    u[1:1001, 0] = 1.0  # on over (0, 1] s, off over (1, 2] s
    q = charge_per_minute_uc(u, t, dev)
    # 39 uC per phase x 50 Hz x 1 s over 2 s = 1950 uC per 2 s -> 58500 uC/min
    assert q[0] == pytest.approx(39.0 * 50.0 * 1.0 / (2.0 / 60.0))
    assert charge_per_minute_uc(np.zeros((t.size, 2)), t, dev).tolist() == [0.0, 0.0]


# ------------------------------------------------------------------ the closed loop


@pytest.fixture(scope="module")
def k1_trace():
    p = problems.k1()
    return closed_loop(p, RtiController(p), ClosedLoopSettings(duration=2.0))


def test_k1_closed_loop_has_the_comfort_metrics(k1_trace, tmp_path):
    tr = k1_trace
    m = tr.metrics
    np.testing.assert_allclose(tr.thresholds, [THR, THR])
    assert set(m["switches_per_s"]) == set(tr.group_names)
    assert set(m["charge_uc_per_min"]) == set(tr.group_names)
    assert set(m["co_contraction"]) == {"knee_flexion"}
    values = [*m["switches_per_s"].values(), m["switches_per_s_max"],
              *m["co_contraction"].values(), m["co_contraction_mean"],
              *m["charge_uc_per_min"].values(), m["charge_uc_per_min_total"]]
    assert all(math.isfinite(v) and v >= 0 for v in values)
    assert m["switches_per_s_max"] == max(m["switches_per_s"].values())
    assert 0.0 <= m["co_contraction_mean"] <= 1.0
    assert m["co_contraction_pooled"] == m["co_contraction"]["knee_flexion"]  # one pair
    assert m["charge_uc_per_min_total"] == pytest.approx(sum(m["charge_uc_per_min"].values()))
    assert m["charge_uc_per_min_total"] > 0  # K1 stimulates
    text = trace_summary_text(tr)
    assert "threshold switches" in text and "co-contraction index" in text
    assert "knee_flexion" in text and "uC/min" in text
    assert f"{m['charge_uc_per_min_total']:.0f} uC/min" in text
    # the trace file carries the thresholds
    paths = write_trace(tr, tmp_path)
    np.testing.assert_allclose(read_trace_npz(paths["npz"])["thresholds"], tr.thresholds)


def test_an_old_trace_file_without_thresholds_reads_with_the_default(k1_trace, tmp_path):
    paths = write_trace(k1_trace, tmp_path)
    with np.load(paths["npz"]) as data:
        old = {k: data[k] for k in data.files if k != "thresholds"}
    np.savez(tmp_path / "old.npz", **old)
    arrays = read_trace_npz(tmp_path / "old.npz")
    assert arrays["thresholds"].shape == (2,) and np.all(np.isnan(arrays["thresholds"]))

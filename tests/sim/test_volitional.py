"""A subject who takes part: volitional activation in the plant and the model, the EMG
path in the loop, the controller using it."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers.rti import RtiController
from emsmpc.errors import ConfigError
from emsmpc.sensing.measurement import Measurement
from emsmpc.sim.closed_loop import closed_loop
from emsmpc.sim.scenario import ClosedLoopSettings
from emsmpc.sim.volitional import VolitionalActivity, volitional_profile

HELP = (VolitionalActivity("knee_extensors", 0.1),)


def test_volitional_activation_adds_torque_like_stimulated_activation(k1):
    """The model's a_vol adds to the activation before the torque: xdot with a = 0.2 and
    a_vol = 0.1 equals xdot with a = 0.3 and no a_vol (the activation's own rate
    aside), and the sum is capped at full activation."""
    m = k1.model
    u = np.zeros(m.nu)
    x_sum = m.state(q=[np.radians(60.0)], qd=[0.0], a=[0.0, 0.3])
    x_part = m.state(q=[np.radians(60.0)], qd=[0.0], a=[0.0, 0.2])
    p_vol = m.parameters(a_vol=[0.0, 0.1])
    f_sum = np.asarray(m.ode(x_sum, u, m.p_nominal), float).ravel()
    f_part = np.asarray(m.ode(x_part, u, p_vol), float).ravel()
    np.testing.assert_allclose(f_part[:2], f_sum[:2], rtol=1e-12, atol=1e-12)
    full = m.state(q=[np.radians(60.0)], qd=[0.0], a=[0.0, 0.95])
    capped = np.asarray(m.ode(full, u, m.parameters(a_vol=[0.0, 0.5])), float).ravel()
    one = np.asarray(m.ode(m.state(q=[np.radians(60.0)], qd=[0.0], a=[0.0, 1.0]), u,
                           m.p_nominal), float).ravel()
    assert capped[1] == pytest.approx(one[1], rel=1e-12)
    with pytest.raises(Exception, match=r"a_vol must be activations in \[0, 1\]"):
        m.parameters(a_vol=[0.0, 1.5])


def test_the_profile_helps_only_while_the_knee_extends(k1):
    t = k1.dt * np.arange(500)
    drive, act = volitional_profile(k1, HELP, t)
    _, qd_ref, _ = k1.reference(t)
    extending = qd_ref[:, 0] < -0.05
    assert np.all(drive[extending, 1] == 0.1) and np.all(drive[~extending, 1] == 0.0)
    assert np.all(act[:, 0] == 0.0) and 0.09 < act[:, 1].max() <= 0.1
    with pytest.raises(ConfigError, match="is not stimulated in K1"):
        volitional_profile(k1, (VolitionalActivity("hip_flexors", 0.1),), t)
    with pytest.raises(ConfigError, match="volitional during must be one of"):
        VolitionalActivity("knee_extensors", 0.1, during="sometimes")
    with pytest.raises(ConfigError, match="volitional level"):
        VolitionalActivity("knee_extensors", 1.2)


def test_the_controller_hands_the_emg_activation_to_its_prediction(k1):
    ctrl = RtiController(k1)
    q, qd = k1.x0[:1], k1.x0[1:2]
    ctrl.step(0.0, Measurement(0.0, q, qd, volitional=np.array([np.nan, 0.2])))
    np.testing.assert_array_equal(ctrl.estimator.a_vol, [0.0, 0.2])
    np.testing.assert_array_equal(ctrl.estimator.p[ctrl.response.volitional_slice()],
                                  [0.0, 0.2])
    ctrl.step(0.02, Measurement(0.02, q, qd, volitional=np.ones(3)))  # malformed: kept
    np.testing.assert_array_equal(ctrl.estimator.a_vol, [0.0, 0.2])


@pytest.mark.slow
def test_a_helping_subject_measured_by_emg(k1):
    """K1 with the knee extensors' own activation 0.1 while the knee extends. With the EMG
    path (synthetic EMG with the stimulator's pulse artefacts and M-waves, online
    processing) the controller's prediction knows the help: the knee tracks within 1.5
    deg and better than without it (measured 0.80 against 0.98 deg); the help cuts the
    extensors' stimulation against a passive subject (measured 3.7 %, the same with and
    without EMG: the disturbance estimate takes up the help too, only later); the EMG
    estimate follows the subject's activation within 0.03 RMS (measured 0.017)."""
    def run(**kw):
        return closed_loop(k1, RtiController(k1), ClosedLoopSettings(duration=10.0, **kw))

    passive = run()
    blind = run(volitional=HELP)
    seen = run(volitional=HELP, emg=True)
    ext = k1.model.stimulated.index("knee_extensors")

    def stim(trace):
        return float(np.sum(trace.u_applied[:, ext]))

    rmse_seen = seen.metrics["rmse_deg"]["knee_flexion"]
    assert rmse_seen <= 1.5
    assert rmse_seen < blind.metrics["rmse_deg"]["knee_flexion"]
    assert stim(seen) <= 0.98 * stim(passive)
    est, true = seen.volitional_measured[:, ext], seen.a_vol[:, ext]
    ok = np.isfinite(est)
    assert ok.mean() > 0.9
    assert np.sqrt(np.mean((est[ok] - true[ok]) ** 2)) <= 0.03


@pytest.mark.slow
def test_a_resisting_subject_is_detected(k1):
    """The knee flexors held at 0.1 throughout (resisting the extensions): the EMG path
    reports it (mean 0.096 after 2 s, within 0.02 of 0.1), the extensors get more
    stimulation than for a passive subject, and the knee still tracks within 1.5 deg."""
    resist = (VolitionalActivity("knee_flexors", 0.1, during="always"),)
    trace = closed_loop(k1, RtiController(k1), ClosedLoopSettings(duration=10.0,
                                                                  volitional=resist, emg=True))
    passive = closed_loop(k1, RtiController(k1), ClosedLoopSettings(duration=10.0))
    flex = k1.model.stimulated.index("knee_flexors")
    assert abs(np.nanmean(trace.volitional_measured[100:, flex]) - 0.1) <= 0.02
    ext = 1 - flex
    assert np.sum(trace.u_applied[:, ext]) > 1.03 * np.sum(passive.u_applied[:, ext])
    assert trace.metrics["rmse_deg"]["knee_flexion"] <= 1.5

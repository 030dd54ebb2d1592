"""The RTI step generated as C (emsmpc.embedded) against the Python controller.

The oracle is the Python RTI controller on the same closed loop: its QP (numpy and BLAS
condensing, DAQP's Python interface on the least-distance form) and the C step's
(CasADi-generated condensing, DAQP's C library on the dense QP) are built by different
code; their first controls must agree. The C step replays the inputs the Python loop
recorded (reference windows, state and disturbance estimates), so both plan from the
same data at every sample.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import linearisation_point

from emsmpc.controllers.comfort import ComfortSettings
from emsmpc.controllers.rti import RtiController
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.embedded.c_step import STATUS, CStep, build
from emsmpc.embedded.replay import Recorder, run_harness
from emsmpc.embedded.step_functions import StepFunctions
from emsmpc.errors import ConfigError
from emsmpc.ocp.problems import k1
from emsmpc.sim.closed_loop import closed_loop

#: Intensity agreement of the two routes: DAQP's C library in the casadi wheel is an
#: older release than its Python package, and where a soft activation row is active the
#: two stop at different slacks (measured: at most 1.7e-5, i.e. 2 uA on a 130 mA scale).
U_TOL = 1e-4


@pytest.fixture(scope="module")
def k1_problem():
    return k1()


@pytest.fixture(scope="module")
def k1_step(k1_problem):
    """The default RTI controller on K1, its generated step compiled, and a 2 s closed
    loop of the Python controller with its inputs recorded."""
    ctrl = RtiController(k1_problem)
    fns = StepFunctions(ctrl)
    built = build(fns)
    rec = Recorder(ctrl)
    trace = closed_loop(k1_problem, ctrl, duration=2.0, seed=3)
    return ctrl, fns, built, rec, trace


def replay(built, fns, rec):
    c = CStep(built, fns.dims, rec.w_init)
    out = []
    for s in rec.samples:
        assert c.prepare(s["q_ref"], s["qd_ref"], s["p"]) == 0
        out.append(c.feedback(s["x_hat"], s["p_hat"]))
    c.close()
    return np.array([u for u, _ in out]), np.array([st for _, st in out])


def test_prepare_builds_the_python_qp(k1_problem):
    """The generated preparation's dense QP equals RtiQp's (numpy and BLAS) at a point
    off the reference: Hessian, linear term, rows, bounds and their sensitivities."""
    ctrl = RtiController(k1_problem)
    fns = StepFunctions(ctrl)
    tr = ctrl.transcription
    w_sol, P0 = linearisation_point(tr, k1_problem)
    lay, m, N = tr.p_layout, tr.problem.model, tr.N
    q_ref = P0[lay["q_ref"]].reshape(N + 1, m.nq)
    qd_ref = P0[lay["qd_ref"]].reshape(N + 1, m.nq)
    r_prev, p = P0[lay["u_prev"]], P0[lay["p"]]
    out = dict(zip(fns.prepare.name_out(),
                   fns.prepare(w_sol, q_ref.T, qd_ref.T, r_prev, p), strict=True))
    w = np.clip(tr.shift(w_sol)[0], tr.lbw, tr.ubw)
    P = tr.parameters(tr.unpack(w)[0][0], q_ref, qd_ref, r_prev, p)
    dense = ctrl.qp_problem.prepare(w, P).dense
    n, mrows = fns.dims.n, fns.dims.m
    np.testing.assert_array_equal(np.asarray(out["w"]).ravel(), w)
    pairs = [("H", dense.hessian()), ("f", dense.f), ("la", dense.la), ("ha", dense.ha),
             ("lu", dense.lu), ("hu", dense.hu), ("F_x", dense.f_x0), ("F_p", dense.f_p),
             ("A_x", dense.a_x0)]
    for name, ref in pairs:
        got = np.asarray(out[name].full()).reshape(np.shape(ref))
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max(),
                                   err_msg=name)
    A = np.asarray(out["A"].full()).reshape(n, mrows).T  # DAQP's row-major (m, n)
    np.testing.assert_allclose(A, dense.A, atol=1e-12)


def test_c_step_gives_the_python_controllers_stimulation(k1_step):
    """Every sample of a 2 s K1 loop: the C step's stimulation is the Python controller's
    command within U_TOL, and every sample solved."""
    _, fns, built, rec, trace = k1_step
    u, status = replay(built, fns, rec)
    assert len(rec.samples) == trace.u.shape[0] == 100
    assert np.all(status == 0), [STATUS[int(s)] for s in set(status)]
    assert np.max(np.abs(u - trace.u)) < U_TOL
    assert np.max(trace.u) > 0.15  # the loop stimulates: the comparison is not of zeros


def test_harness_reproduces_the_library(k1_step, tmp_path):
    """The C harness (no Python) reads the recorded samples and writes the same
    stimulation as the library called from Python, with its timings."""
    _, fns, built, rec, _ = k1_step
    u_lib, _ = replay(built, fns, rec)
    out = run_harness(built.harness, rec, tmp_path)
    np.testing.assert_allclose(out["u"], u_lib, atol=1e-12)
    assert np.all(out["status"] == 0)
    assert np.all(out["prep_s"] > 0) and np.all(out["feedback_s"] > 0)


def test_a_non_finite_or_unprepared_sample_ramps_down(k1_step):
    """NaN in the estimate, or a feedback without a preparation: the output ramps down
    from the last command by the safety layer's ramp rate and the status says why."""
    ctrl, fns, built, rec, _ = k1_step
    c = CStep(built, fns.dims, rec.w_init)
    s = rec.samples[0]
    c.prepare(s["q_ref"], s["qd_ref"], s["p"])
    u0, st = c.feedback(s["x_hat"], s["p_hat"])
    assert st == 0 and np.max(u0) > 0.1
    ramp = ctrl.safety.limits.ramp_rate
    x_bad = s["x_hat"].copy()
    x_bad[1] = np.nan
    c.prepare(s["q_ref"], s["qd_ref"], s["p"])
    u1, st = c.feedback(x_bad, s["p_hat"])
    assert STATUS[st] == "fallback: non-finite estimate"
    np.testing.assert_allclose(u1, np.maximum(u0 - ramp, 0.0))
    u2, st = c.feedback(s["x_hat"], s["p_hat"])  # no prepare since
    assert STATUS[st] == "fallback: not prepared"
    np.testing.assert_allclose(u2, np.maximum(u1 - ramp, 0.0))
    c.close()


def test_output_within_the_safety_limits(k1_problem):
    """A low ceiling and a tight rate limit: the C step's output never exceeds the
    ceiling and rises by at most du_max per sample, whatever the plan asked for."""
    m = k1_problem.model
    limits = SafetyLimits(u_max=0.2, du_max=0.02)
    safety = SafetyLayer(limits, m.stimulated, m.device, k1_problem.q_min, k1_problem.q_max,
                         m.free_joints)
    ctrl = RtiController(k1_problem, safety=safety)
    fns = StepFunctions(ctrl)
    built = build(fns)
    rec = Recorder(ctrl)
    trace = closed_loop(k1_problem, ctrl, duration=0.6, seed=3)
    u, status = replay(built, fns, rec)
    assert np.all(status == 0)
    assert u.max() <= 0.2 + 1e-15 and np.isclose(u.max(), 0.2)
    assert np.all(np.diff(np.vstack([np.zeros(2), u]), axis=0) <= 0.02 + 1e-12)
    assert np.max(np.abs(u - trace.u)) < U_TOL


@pytest.mark.parametrize("kwargs, field", [
    ({"recruitment": "smooth", "comfort": ComfortSettings(hold_s=0.0)}, "recruitment"),
    ({"comfort": ComfortSettings(reciprocal=True)}, "reciprocal"),
    ({"condense": False}, "condense"),
])
def test_refuses_what_the_generated_step_does_not_cover(k1_problem, kwargs, field):
    ctrl = RtiController(k1_problem, qp="osqp", **kwargs)
    with pytest.raises(ConfigError, match=field):
        StepFunctions(ctrl)

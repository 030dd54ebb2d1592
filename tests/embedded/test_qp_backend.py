"""The compiled C step as the Python RTI controller's QP (emsmpc.embedded.qp_backend).

Oracle: the same controller with its Python QP (RtiQp) on the same closed loop (same
plant, noise and seed). The two solve the same QP by different code, so the loops must
stay together sample by sample.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import linearisation_point

from emsmpc.controllers.comfort import ComfortSettings
from emsmpc.controllers.rti import RtiController
from emsmpc.embedded.qp_backend import CStepQp, use_c_step
from emsmpc.errors import ConfigError
from emsmpc.ocp.problems import k1, l5
from emsmpc.sim.closed_loop import closed_loop


@pytest.fixture(scope="module")
def k1_problem():
    return k1()


@pytest.fixture(scope="module")
def k1_python_loop(k1_problem):
    return closed_loop(k1_problem, RtiController(k1_problem), duration=2.0, seed=3)


@pytest.mark.parametrize("qp, tol", [("daqp", 1e-6), ("hpipm", 1e-3)])
def test_the_c_step_runs_the_python_controllers_loop(k1_problem, k1_python_loop, qp, tol):
    """A 2 s K1 loop with the C step as the QP: the same stimulation as with RtiQp, sample
    by sample (DAQP: measured 4.8e-8; HPIPM's interior point at its default tolerance,
    1e-6: measured 3.4e-4 of full scale, a twentieth of the stimulator's 1 mA step, and
    2e-5 rad), no fallback, and the controller reports the C step."""
    ctrl = RtiController(k1_problem)
    built = use_c_step(ctrl, qp=qp)
    trace = closed_loop(k1_problem, ctrl, duration=2.0, seed=3)
    ref = k1_python_loop
    assert built.qp == qp and ctrl.name == f"rti-c-{qp}"
    assert ctrl.info["linearisation_status"].startswith("c-step")
    assert not any(trace.fallback) and np.max(ref.u) > 0.15
    np.testing.assert_allclose(trace.u, ref.u, atol=tol)
    np.testing.assert_allclose(trace.q, ref.q, atol=tol / 10)


def test_one_step_is_rtiqps(k1_problem):
    """CStepQp.step at a point off the reference gives RtiQp's step on the whole decision
    vector."""
    ctrl = RtiController(k1_problem)
    python = ctrl.qp_problem
    use_c_step(ctrl, qp="daqp")
    tr = ctrl.transcription
    w, P = linearisation_point(tr, k1_problem)
    ref = python.step(w, P)
    got = ctrl.qp_problem.step(w, P)
    assert got.success and ref.success
    scale = np.abs(w + ref.dw).max()
    np.testing.assert_allclose(got.dw, ref.dw, atol=1e-10 * scale)


def test_the_c_qp_refuses_what_it_does_not_cover(k1_problem):
    ctrl = RtiController(k1_problem)
    use_c_step(ctrl, qp="daqp")
    with pytest.raises(ConfigError, match="already runs a C step"):
        use_c_step(ctrl)
    qp: CStepQp = ctrl.qp_problem
    w, P = linearisation_point(ctrl.transcription, k1_problem)
    x0 = P[ctrl.transcription.p_layout["x0"]]
    first = qp.prepare(w, P)
    with pytest.raises(ConfigError, match="u_upper, x_gradient"):
        qp.feedback(first, x0, u_upper=np.zeros((2, ctrl.N)))
    qp.prepare(w, P)
    with pytest.raises(RuntimeError, match="only its last prepared QP"):
        qp.feedback(first, x0)
    comfort = RtiController(k1_problem, comfort=ComfortSettings(reciprocal=True))
    with pytest.raises(ConfigError, match="reciprocal"):
        use_c_step(comfort)


def test_a_singular_preparation_is_not_finite(k1_problem):
    """A linearisation point with NaN makes the C preparation fail: the step says it is
    not finite (the controller then restarts its linearisation), with no QP solved."""
    ctrl = RtiController(k1_problem)
    use_c_step(ctrl, qp="daqp")
    w, P = linearisation_point(ctrl.transcription, k1_problem)
    w = w.copy()
    w[3] = np.nan
    step = ctrl.qp_problem.step(w, P)
    assert not step.success and not step.finite and np.all(step.dw == 0)


@pytest.mark.slow
def test_the_c_step_runs_the_l5_loop(cores):
    """L5 (collocation, 10 groups) for 1 s with the C step's default QP solver: the
    Python controller's stimulation to 1e-3 of full scale (the soft rows' slack; with
    HPIPM's interior point its tolerance, 1e-6: measured 1.1e-4; the stimulator's step is
    7.7e-3) and no fallback (a relaxed deadline: the first sample's set-up and a loaded
    test machine are not what this checks)."""
    problem = l5()
    ref = closed_loop(problem, RtiController(problem, deadline_s=10.0), duration=1.0, seed=3)
    ctrl = RtiController(problem, deadline_s=10.0)
    use_c_step(ctrl)
    trace = closed_loop(problem, ctrl, duration=1.0, seed=3)
    assert not any(trace.fallback)
    np.testing.assert_allclose(trace.u, ref.u, atol=1e-3)


def test_the_c_step_iterates_the_gauss_newton_sqp(k1_problem):
    """Converged NMPC (Gauss-Newton SQP) with each iteration one C step, the range of
    motion kept as bounded states: the same converged stimulation as with the Python QP
    over a 1 s K1 loop (both stop at an estimated 1e-4 from the optimum), and no
    fallback."""
    from emsmpc.controllers.nmpc import NmpcController

    ref_ctrl = NmpcController(k1_problem, deadline_s=10.0)
    ref = closed_loop(k1_problem, ref_ctrl, duration=1.0, seed=3)
    ctrl = NmpcController(k1_problem, deadline_s=10.0)
    built = use_c_step(ctrl, qp="daqp")
    trace = closed_loop(k1_problem, ctrl, duration=1.0, seed=3)
    assert ctrl.name == "nmpc-gn-c-daqp" and built.qp == "daqp"
    assert not any(trace.fallback) and not any(ref.fallback)
    np.testing.assert_allclose(trace.u, ref.u, atol=1e-4)
    with pytest.raises(ConfigError, match="already runs a C step"):
        use_c_step(ctrl)


def test_an_nmpc_with_another_solver_is_refused(k1_problem):
    from emsmpc.controllers.nmpc import NmpcController, solver_for

    ctrl = NmpcController(k1_problem, solver=solver_for("ipopt"))
    with pytest.raises(ConfigError, match="iterates the Gauss-Newton SQP"):
        use_c_step(ctrl)

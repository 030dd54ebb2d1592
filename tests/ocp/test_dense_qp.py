"""The QP condensed onto the controls (qp="daqp") against the stage-structured QP it
comes from: the same constraints and cost on the expanded step, the same solution as
OSQP solved tightly, and a feedback phase that moves with x0, the disturbance, the
control bounds and a state gradient exactly as the re-solved QP does."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import linearisation_point as _point
from helpers import planning_transcription as _transcription

from emsmpc.controllers.rti import RtiController
from emsmpc.errors import ConfigError
from emsmpc.ocp import problems
from emsmpc.ocp.qp import RtiQp

TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 400000, "polishing": True}


def _small(name):
    return problems.k1(N=8) if name == "K1" else problems.l5(N=5)


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_expanded_controls_meet_the_stage_qp_and_its_cost(name):
    """For any controls du, the expanded step dv satisfies the stage QP's equalities
    J dv = -g (to 1e-10), and the dense cost 1/2 du'Hc du + fc'du differs from the stage
    QP's cost 1/2 dv'H dv + q'dv by the same constant for every du."""
    pb = _small(name)
    tr = _transcription(pb)
    qp = RtiQp(tr, "daqp")
    w, P = _point(tr, pb)
    prepared = qp.prepare(w, P)
    dense = prepared.dense
    assert dense is not None
    J = sp.csc_matrix((prepared.J_values, qp._J_pattern.indices, qp._J_pattern.indptr),
                      shape=qp._J_pattern.shape)
    H = qp.structure.H.toarray()
    rng = np.random.default_rng(0)
    zero = np.zeros(pb.model.nx)
    offsets = []
    for _ in range(4):
        du = rng.normal(size=dense.n)
        dv = qp._dense.expand(dense, du, zero)
        np.testing.assert_allclose(J @ dv, -prepared.g, rtol=0, atol=1e-10)
        sparse_cost = 0.5 * dv @ H @ dv + prepared.q @ dv
        dense_cost = 0.5 * du @ dense.hessian() @ du + dense.f @ du
        offsets.append(sparse_cost - dense_cost)
    assert np.ptp(offsets) < 1e-8 * max(1.0, abs(offsets[0]))
    # The general rows are the activation states of x_1..N, moved by du.
    a = pb.model.slices()["a"]
    du = rng.normal(size=dense.n)
    dv, dv0 = qp._dense.expand(dense, du, zero), qp._dense.expand(dense, 0 * du, zero)
    act = qp._x_pos[a, 1:].T.ravel()
    np.testing.assert_allclose(dense.A @ du, dv[act] - dv0[act], rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_daqp_step_is_the_tightly_solved_osqp_step(name):
    """The whole step dw (states, controls, collocation states) of qp="daqp" and of OSQP
    at 1e-10 on the same linearisation: within 1e-5, with bounds active."""
    pb = _small(name)
    tr = _transcription(pb)
    w, P = _point(tr, pb)
    a = RtiQp(tr, "osqp", osqp_settings=TIGHT).step(w, P)
    b = RtiQp(tr, "daqp").step(w, P)
    assert a.success and b.success and b.status == "solved"
    np.testing.assert_allclose(b.dw, a.dw, rtol=0, atol=1e-5)
    u = (w + b.dw)[tr.u_idx]
    assert np.any(u < 1e-9) and np.abs(b.dw).max() > 1e-2  # active bounds, a real step


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_feedback_moves_with_x0_disturbance_bounds_and_gradient_like_a_resolve(name):
    """Prepared at one x0 and p, fed back at another x0, another p, lowered control
    bounds and a state gradient: the dense feedback equals OSQP's feedback of the same
    prepared QP (which patches the stage QP's rows and re-solves it) within 1e-5."""
    pb = _small(name)
    tr = _transcription(pb)
    w, P = _point(tr, pb)
    m = pb.model
    steps = []
    for backend in ("osqp", "daqp"):
        qp = RtiQp(tr, backend, osqp_settings=TIGHT if backend == "osqp" else None)
        prepared = qp.prepare(w, P)
        # The joints moved, the activations rose (x_0 must stay inside its bounds).
        x0 = P[tr.p_layout["x0"]] + 0.02 * np.sin(np.arange(m.nx) + 1.0)
        x0[m.slices()["a"]] = P[tr.p_layout["x0"]][m.slices()["a"]] + 0.01
        p = prepared.p + 0.5 * np.cos(np.arange(prepared.p.size))
        u_upper = np.full((m.nu, pb.N), np.inf)
        u_upper[0, ::2] = 0.05
        G = np.zeros((m.nx, pb.N + 1))
        G[m.slices()["a"]] = 2.0
        steps.append(qp.feedback(prepared, x0, p, u_upper, G))
    assert steps[0].success and steps[1].success
    np.testing.assert_allclose(steps[1].dw, steps[0].dw, rtol=0, atol=1e-5)
    # The lowered bounds hold on the new plan.
    u = (w + steps[1].dw)[tr.u_idx]
    assert np.all(u[0, ::2] <= 0.05 + 1e-9)


def test_daqp_needs_the_condensed_qp():
    pb = problems.k1(N=4)
    with pytest.raises(ConfigError, match="condense"):
        RtiQp(_transcription(pb), "daqp", condense=False)


def test_daqp_is_the_controllers_default_and_plans_what_osqp_plans():
    """RTI's default backend is DAQP, and its first plan 2 deg off the nominal start is
    OSQP's (tight) within 1e-5."""
    pb = problems.k1()
    x = pb.x0.copy()
    x[0] -= np.radians(2.0)
    args = (0.0, x, pb.model.p_nominal, np.zeros(pb.model.nu))
    default = RtiController(pb, deadline_s=10.0)
    assert default.qp == "daqp" and default.info["qp"] == "daqp"
    osqp = RtiController(pb, qp="osqp", deadline_s=10.0, osqp_settings=TIGHT)
    a, b = osqp._plan(*args), default._plan(*args)
    assert a.success and b.success
    np.testing.assert_allclose(b.u, a.u, atol=1e-5)
    assert b.u[0].max() > 0.1

"""Gauss-Newton SQP on the RTI QP against Ipopt on the same horizon NLP: the same optimum
from a warm start, the range of motion kept, and converged NMPC that plans what Ipopt
plans."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.receding import planning_problem
from emsmpc.errors import ConfigError
from emsmpc.ocp import problems
from emsmpc.ocp.qp.sqp import GaussNewtonOptions, GaussNewtonSqp, remaining_distance
from emsmpc.ocp.solvers import IpoptOptions, NlpSolver
from emsmpc.ocp.transcription import controller_transcription, transcribe


def _case(name):
    pb = problems.k1(N=10) if name == "K1" else problems.l5(N=5)
    plan = planning_problem(pb)
    tr = transcribe(plan, pb.N, controller_transcription(plan))
    t = 0.4 + pb.dt * np.arange(pb.N + 1)
    q_ref, qd_ref, _ = pb.reference(t)
    x0 = pb.x0.copy()
    x0[0] += np.radians(2.0)  # 2 deg off the reference
    u_prev = np.full(pb.model.nu, 0.1)
    P = tr.parameters(x0, q_ref, qd_ref, u_prev, pb.model.p_nominal)
    return pb, tr, P, tr.reference_guess(x0, q_ref, qd_ref, u_prev)


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_gauss_newton_sqp_reaches_ipopts_optimum(name):
    """From Ipopt's optimum of a nearby problem (the warm start a receding horizon has),
    the SQP converges (step <= 1e-8) to Ipopt's optimum at 1e-10: objective within 1e-7
    relative, every variable within 1e-5, in a handful of QPs."""
    _pb, tr, P, guess = _case(name)
    ipopt = NlpSolver(tr, IpoptOptions(expand=True, tol=1e-10))
    ref = ipopt.solve(P, guess)
    assert ref.success
    P_near = P.copy()
    P_near[tr.p_layout["x0"]] += 0.01  # the previous sample's problem
    warm = ipopt.solve(P_near, guess).w
    sqp = GaussNewtonSqp(tr, GaussNewtonOptions(tol=1e-8, max_iter=50))
    res = sqp.solve(P, warm)
    assert res.success and res.status == "converged" and res.iterations <= 25
    f = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
    fa, fb = float(f(res.w, P)), float(f(ref.w, P))
    assert abs(fa - fb) <= 1e-7 * abs(fb)
    np.testing.assert_allclose(res.w, ref.w, rtol=0, atol=1e-5)


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_the_stopping_estimate_bounds_the_distance_to_the_optimum(name):
    """Stopped at each tolerance from the warm start a receding horizon has, the iterate
    is within that tolerance (max norm over w) of Ipopt's optimum at 1e-10, and a looser
    tolerance never takes more QPs."""
    _pb, tr, P, guess = _case(name)
    ipopt = NlpSolver(tr, IpoptOptions(expand=True, tol=1e-10))
    ref = ipopt.solve(P, guess)
    P_near = P.copy()
    P_near[tr.p_layout["x0"]] += 0.01
    warm = ipopt.solve(P_near, guess).w
    iterations = []
    for tol in (1e-3, 1e-4, 1e-5, 1e-6):
        res = GaussNewtonSqp(tr, GaussNewtonOptions(tol=tol)).solve(P, warm)
        assert res.success
        assert np.max(np.abs(res.w - ref.w)) <= tol
        iterations.append(res.iterations)
    assert iterations == sorted(iterations) and iterations[0] < iterations[-1]


def test_remaining_distance_is_exact_on_a_geometric_sequence():
    """Steps r^k contract at r: what is left after step k is the tail sum r^(k+1)/(1-r);
    after one or two steps the estimate is the step; a step that grew makes it inf
    until two more steps have contracted."""
    r = 0.3
    for k in (3, 4, 6):
        tail = sum(r**j for j in range(k + 1, 200))
        steps = [r**j for j in range(1, k + 1)]
        assert remaining_distance(steps) == pytest.approx(tail, rel=1e-12)
    assert remaining_distance([0.5]) == 0.5
    assert remaining_distance([0.5, 0.01]) == 0.01  # only the first ratio: the step too
    bump = [0.1, 0.01, 0.02, 1e-4]
    assert remaining_distance(bump) == np.inf
    assert remaining_distance([*bump, 1e-5]) == pytest.approx(1e-5 * 0.1 / 0.9)


def test_the_sqp_keeps_the_range_of_motion():
    """The knee's range narrowed so that the optimal extension would cross it: the SQP's
    plan stops at the bound, as Ipopt's does (RTI's QP leaves the range of motion to the
    safety layer; the SQP keeps it as QP rows)."""
    _pb, tr, P, guess = _case("K1")
    ipopt = NlpSolver(tr, IpoptOptions(expand=True, tol=1e-10))
    free = ipopt.solve(P, guess)
    q_free = free.w[tr.x_idx[0, 1:]]
    lbw = tr.lbw.copy()
    lbw[tr.x_idx[0, 1:]] = q_free.min() + 0.01  # 0.57 deg above the unconstrained minimum
    narrow = dataclasses.replace(tr, lbw=lbw)
    ref = NlpSolver(narrow, IpoptOptions(expand=True, tol=1e-10)).solve(P, free.w)
    res = GaussNewtonSqp(narrow, GaussNewtonOptions(tol=1e-8, max_iter=50)).solve(
        P, np.clip(free.w, lbw, tr.ubw))
    assert ref.success and res.success
    q = res.w[tr.x_idx[0, 1:]]
    assert q.min() >= lbw[tr.x_idx[0, 1]] - 1e-7  # at the bound, not past it
    assert np.abs(q - lbw[tr.x_idx[0, 1]]).min() < 1e-6
    np.testing.assert_allclose(res.w, ref.w, rtol=0, atol=1e-5)


def test_a_time_budget_stops_the_sqp_on_a_usable_iterate():
    """A budget too short for a second QP: one QP, the same iterate as the first QP of
    the unlimited solve (what RTI plans), reported a success that says so; a budget far
    longer than the solve changes nothing."""
    _pb, tr, P, guess = _case("K1")
    warm = NlpSolver(tr, IpoptOptions(expand=True, tol=1e-10)).solve(P, guess).w
    P_off = P.copy()
    P_off[tr.p_layout["x0"]] += 0.01
    short = GaussNewtonSqp(tr, GaussNewtonOptions(time_budget_s=1e-9)).solve(P_off, warm)
    first = GaussNewtonSqp(tr, GaussNewtonOptions(max_iter=1)).solve(P_off, warm)
    free = GaussNewtonSqp(tr, GaussNewtonOptions()).solve(P_off, warm)
    long = GaussNewtonSqp(tr, GaussNewtonOptions(time_budget_s=100.0)).solve(P_off, warm)
    assert short.success and short.iterations == 1
    assert short.status.startswith("time budget: 1 QPs, an estimated")
    np.testing.assert_array_equal(short.w, first.w)
    assert free.iterations > 1 and free.status == "converged"
    assert long.status == "converged" and long.iterations == free.iterations
    np.testing.assert_array_equal(long.w, free.w)


def test_the_nmpcs_default_sqp_keeps_within_its_deadline():
    """The default solver's budget is 3/4 of the controller's deadline; options given
    explicitly are kept as they are."""
    pb = problems.k1(N=3)
    assert NmpcController(pb).solver.options.time_budget_s == pytest.approx(0.75 * pb.dt)
    ctrl = NmpcController(pb, deadline_s=0.04)
    assert ctrl.solver.options.time_budget_s == pytest.approx(0.03)
    given = NmpcController(pb, solver=GaussNewtonOptions(tol=1e-6))
    assert given.solver.options.time_budget_s is None and given.solver.options.tol == 1e-6


@pytest.mark.parametrize("kwargs", [{"max_iter": 0}, {"tol": -1.0}, {"time_budget_s": 0.0}])
def test_bad_options_name_the_field(kwargs):
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        GaussNewtonOptions(**kwargs)


def test_gn_nmpc_plans_what_ipopt_nmpc_plans():
    """The NMPC with the SQP and with Ipopt at its default tolerance, 2 deg off the start:
    the same first stimulation within 0.005 (intensity units)."""
    pb = problems.k1()
    x = pb.x0.copy()
    x[0] -= np.radians(2.0)
    args = (0.0, x, pb.model.p_nominal, np.zeros(pb.model.nu))
    gn = NmpcController(pb, solver=GaussNewtonOptions(), deadline_s=10.0)
    ip = NmpcController(pb, solver=IpoptOptions(expand=True), deadline_s=10.0)
    gn.reset(pb.x0)
    a, b = gn._plan(*args), ip._plan(*args)
    assert a.success and b.success
    np.testing.assert_allclose(gn.to_stimulation(a.u[0]), ip.to_stimulation(b.u[0]),
                               atol=0.005)
    assert gn.name == "nmpc-gn" and np.abs(b.u[0]).max() > 0.05

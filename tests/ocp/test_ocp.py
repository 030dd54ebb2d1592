"""Offline optimal control: transcriptions and solvers against oracles and each other."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.ocp import problems
from emsmpc.ocp.costs import tracking_cost, weight_matrix
from emsmpc.ocp.integrators import collocation_matrices, rk4
from emsmpc.ocp.offline import OfflineOptimizer
from emsmpc.ocp.solvers import FatropOptions, IpoptOptions, NlpSolver, SqpOptions
from emsmpc.ocp.transcription import TranscriptionOptions, transcribe

MS = TranscriptionOptions(scheme="ms")
COLLOCATION = TranscriptionOptions(scheme="collocation")


@pytest.fixture(scope="module")
def k1_solutions(k1):
    """K1 over its 5 s period with each transcription and solver, from a cold start."""
    cases = {
        ("ms", "ipopt"): (MS, IpoptOptions()),
        ("collocation", "ipopt"): (COLLOCATION, IpoptOptions()),
        ("ms", "fatrop"): (MS, FatropOptions()),
    }
    return {key: OfflineOptimizer(k1, 5.0, tr, sv).solve() for key, (tr, sv) in cases.items()}


@pytest.fixture(scope="module")
def l5_solutions(l5):
    """L5 over 0.5 s (N = 25), collocation, Ipopt and fatrop, from a cold start."""
    return {
        name: OfflineOptimizer(l5, 0.5, COLLOCATION, options).solve()
        for name, options in (("ipopt", IpoptOptions(expand=True)),
                              ("fatrop", FatropOptions(expand=True)))
    }


# ---------------------------------------------------------------- linear-quadratic oracle


class LinearModel:
    """xdot = A x + B u: the K1 ODE linearised at a held pose (deviation coordinates)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, nq: int) -> None:
        self.nx, self.nu = B.shape
        self.nq, self.np_ = nq, 0
        self.p_nominal = np.zeros(0)
        self.x_min, self.x_max = np.full(self.nx, -np.inf), np.full(self.nx, np.inf)
        x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("p", 0)
        self.ode = ca.Function("lin", [x, u, p], [ca.DM(A) @ x + ca.DM(B) @ u],
                               ["x", "u", "p"], ["xdot"])


def _lqr_rollout(Ad, Bd, Q, R, S, tf, x0, N):
    """Finite-horizon LQR with the smoothness term: z = [x; u_prev], cost
    sum x'Qx + u'Ru + (u - v)'S(u - v) + tf x_N'Q x_N; returns u (N, nu)."""
    nx, nu = Bd.shape
    Az = np.block([[Ad, np.zeros((nx, nu))], [np.zeros((nu, nx + nu))]])
    Bz = np.vstack([Bd, np.eye(nu)])
    Qz = np.block([[Q, np.zeros((nx, nu))], [np.zeros((nu, nx)), S]])
    Nz = np.vstack([np.zeros((nx, nu)), -S])
    P = np.block([[tf * Q, np.zeros((nx, nu))], [np.zeros((nu, nx + nu))]])
    gains = []
    for _ in range(N):
        K = np.linalg.solve(R + S + Bz.T @ P @ Bz, Bz.T @ P @ Az + Nz.T)
        P = Qz + Az.T @ P @ Az - (Az.T @ P @ Bz + Nz) @ K
        gains.append(K)
    z = np.concatenate([x0, np.zeros(nu)])
    us = []
    for K in reversed(gains):
        u = -K @ z
        us.append(u)
        z = Az @ z + Bz @ u
    return np.array(us)


def test_transcribed_lq_problem_equals_closed_form_lqr(k1):
    m = k1.model
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    xdot = m.ode(x, u, ca.DM(m.p_nominal))
    jac = ca.Function("AB", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    x_e = m.state([np.radians(60.0)], [0.0], [0.2, 0.5])
    A, B = (np.array(v) for v in jac(x_e, [0.25, 0.45]))
    lin = LinearModel(A, B, m.nq)
    N, substeps = 30, 2
    free = np.full(m.nq, np.inf)
    pr = replace(k1, model=lin, x0=np.zeros(m.nx), q_min=-free, q_max=free,
                 u_min=np.full(m.nu, -np.inf), u_max=np.full(m.nu, np.inf))
    tr = transcribe(pr, N, TranscriptionOptions(scheme="ms", substeps=substeps))
    x0 = np.array([0.3, -0.5, 0.1, -0.2])
    zeros = np.zeros((N + 1, m.nq))
    res = NlpSolver(tr, IpoptOptions(tol=1e-12)).solve(
        tr.parameters(x0, zeros, zeros), np.zeros(tr.n_w)
    )
    assert res.success
    _, u_nlp = tr.unpack(res.w)

    F = rk4(lin, k1.dt, substeps)
    Ad = np.column_stack([np.array(F(e, np.zeros(m.nu), [])).ravel() for e in np.eye(m.nx)])
    Bd = np.column_stack([np.array(F(np.zeros(m.nx), e, [])).ravel() for e in np.eye(m.nu)])
    s = k1.settings
    Q = np.diag([s.Wq] * m.nq + [s.Wv] * m.nq + [0.0] * (m.nx - 2 * m.nq))
    u_lqr = _lqr_rollout(Ad, Bd, Q, s.R * np.eye(m.nu), s.S * np.eye(m.nu),
                         s.terminal_factor, x0, N)
    np.testing.assert_allclose(u_nlp, u_lqr, rtol=1e-6, atol=1e-8)
    assert np.abs(u_lqr).max() > 0.05  # the problem is not trivial


# ------------------------------------------------------------------ derivative oracles


@pytest.mark.parametrize(("name", "scheme", "N"), [("K1", "ms", 4), ("L5", "collocation", 3)])
def test_nlp_gradient_and_jacobian_match_finite_differences(name, scheme, N):
    pr = problems.PROBLEMS[name]()
    tr = transcribe(pr, N, TranscriptionOptions(scheme=scheme, substeps=2))
    w, P = tr.nlp["x"], tr.nlp["p"]
    fg = ca.Function("fg", [w, P], [tr.nlp["f"], tr.nlp["g"], ca.gradient(tr.nlp["f"], w),
                                    ca.jacobian(tr.nlp["g"], w)])
    rng = np.random.default_rng(5)
    lo = np.where(np.isfinite(tr.lbw), tr.lbw, -1.0)
    hi = np.where(np.isfinite(tr.ubw), tr.ubw, 1.0)
    w0 = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
    t = pr.dt * np.arange(N + 1)
    q, qd, _ = pr.reference(t)
    P0 = tr.parameters(pr.x0, q, qd, rng.uniform(0, 1, pr.model.nu))
    _, _, grad, jac = fg(w0, P0)
    grad, jac = np.array(grad).ravel(), np.array(jac)
    h = 1e-6
    for _ in range(20):
        d = rng.normal(size=tr.n_w)
        fp, gp, _, _ = fg(w0 + h * d, P0)
        fm, gm, _, _ = fg(w0 - h * d, P0)
        df = (float(fp) - float(fm)) / (2 * h)
        dg = (np.array(gp) - np.array(gm)).ravel() / (2 * h)
        assert df == pytest.approx(grad @ d, rel=1e-5, abs=1e-5)
        np.testing.assert_allclose(dg, jac @ d, rtol=1e-5, atol=1e-5 * (1 + np.abs(dg).max()))


def test_collocation_quadrature_weights_integrate_polynomials_exactly():
    for points in ("radau", "legendre"):
        for d in (1, 2, 3, 4):
            tau, _, B = collocation_matrices(d, points)
            for power in range(d):  # a degree-(d-1) slope is integrated exactly
                assert np.dot(B, tau[1:] ** power) == pytest.approx(1.0 / (power + 1))


# ------------------------------------------------------------------ solves of K1 and L5


@pytest.mark.slow
def test_k1_converges_from_cold_start_and_tracks_within_bounds(k1, k1_solutions):
    """RMSE bound 0.5 deg: the nominal model can follow the 2 s moves with activation
    lag only; what is left is the effort/smoothness trade-off (R, S) against Wq."""
    for key, sol in k1_solutions.items():
        assert sol.success, (key, sol.status)
        assert sol.rmse_deg()["knee_flexion"] < 0.5, key
        assert np.all(sol.q >= k1.q_min - 1e-9) and np.all(sol.q <= k1.q_max + 1e-9)
        assert np.all(sol.u >= -1e-9) and np.all(sol.u <= 1 + 1e-9)
        assert sol.u.max() > 0.15  # it really stimulates (above the recruitment threshold)


@pytest.mark.slow
def test_k1_multiple_shooting_and_collocation_agree(k1_solutions):
    """RK4 (M = 1) and Radau-3 discretise the same ODE: objectives within 1e-4 relative,
    trajectories within 0.05 deg."""
    ms, co = k1_solutions[("ms", "ipopt")], k1_solutions[("collocation", "ipopt")]
    assert co.objective == pytest.approx(ms.objective, rel=1e-4)
    assert np.degrees(np.abs(co.q - ms.q)).max() < 0.05
    np.testing.assert_allclose(co.u, ms.u, atol=5e-3)


@pytest.mark.slow
def test_k1_ipopt_and_fatrop_agree(k1_solutions):
    ip, fa = k1_solutions[("ms", "ipopt")], k1_solutions[("ms", "fatrop")]
    assert fa.objective == pytest.approx(ip.objective, rel=1e-6)
    np.testing.assert_allclose(fa.u, ip.u, atol=1e-4)


@pytest.mark.slow
def test_l5_converges_with_ipopt_and_fatrop_agrees(l5, l5_solutions):
    ip, fa = l5_solutions["ipopt"], l5_solutions["fatrop"]
    assert ip.success and fa.success, (ip.status, fa.status)
    assert fa.objective == pytest.approx(ip.objective, rel=1e-6)
    np.testing.assert_allclose(fa.u, ip.u, atol=1e-4)
    assert max(ip.rmse_deg().values()) < 0.5
    assert np.all(ip.q >= l5.q_min - 1e-9) and np.all(ip.q <= l5.q_max + 1e-9)
    assert np.all(ip.u >= -1e-9) and np.all(ip.u <= 1 + 1e-9)


def _replay(problem, sol):
    """q of the solution's controls integrated by CVODES at tight tolerance (rel 1e-10)."""
    from emsmpc.sim.plant import Plant

    plant = Plant(problem.model, dt=problem.dt, output_dt=problem.dt, rtol=1e-10, atol=1e-12)
    plant.reset(sol.x[0])
    q = [plant.q]
    for u in np.clip(sol.u, 0.0, 1.0):
        plant.step(u)
        q.append(plant.q)
    return np.array(q)


@pytest.mark.slow
def test_transcriptions_match_a_tight_tolerance_integration(k1, l5, k1_solutions, l5_solutions):
    """The chosen integrators are accurate: the optimal controls replayed through CVODES
    reproduce the optimiser's trajectory. Measured: K1 RK4 (M = 1 at 20 ms) and Radau-3
    within 0.01 deg over 5 s; L5 Radau-3 within 0.05 deg over 0.5 s."""
    for key in (("ms", "ipopt"), ("collocation", "ipopt")):
        sol = k1_solutions[key]
        err = np.degrees(np.abs(_replay(k1, sol) - sol.q)).max()
        assert err < 0.01, (key, err)
    sol = l5_solutions["fatrop"]
    err = np.degrees(np.abs(_replay(l5, sol) - sol.q)).max()
    assert err < 0.05, err


@pytest.mark.slow
def test_a_file_reference_shorter_than_the_horizon_is_rejected(k1):
    from emsmpc.ocp.references import SampledReference

    ref = SampledReference(("knee_flexion",), np.array([0.0, 1.0]),
                           np.radians([[90.0], [80.0]]))
    pr = problems.k1(reference=ref)
    with pytest.raises(ConfigError, match="shorter than the horizon"):
        OfflineOptimizer(pr, 2.0, MS, IpoptOptions()).solve()


def test_warm_start_reuses_the_solution(k1):
    opt = OfflineOptimizer(k1, 1.0, MS, IpoptOptions())
    cold = opt.solve()
    warm = opt.solve(warm_start=cold)
    assert warm.success and warm.iterations < cold.iterations
    assert warm.objective == pytest.approx(cold.objective, rel=1e-7)


def test_simulated_initial_guess_is_the_unstimulated_model_and_converges(k1):
    opt = OfflineOptimizer(k1, 1.0, MS, IpoptOptions())
    w = opt.initial_guess("simulate", k1.x0)
    x, u = opt.transcription.unpack(w)
    assert np.all(u == 0.0) and np.all(x[:, 2:] == 0.0)  # no stimulation, no activation
    # The unstimulated knee at 90 deg is pushed toward extension by its passive moment.
    assert x[-1, 0] < k1.x0[0] - np.radians(2.0)
    sol = opt.solve(initial_guess="simulate")
    assert sol.success
    assert sol.objective == pytest.approx(opt.solve().objective, rel=1e-6)
    with pytest.raises(ConfigError, match="initial_guess must be one of"):
        opt.initial_guess("zeros", k1.x0)


@pytest.mark.slow
def test_solution_reports_terms_torques_and_status(k1_solutions):
    sol = k1_solutions[("ms", "ipopt")]
    assert sum(sol.cost_terms.values()) == pytest.approx(sol.objective, rel=1e-9)
    assert sol.q.shape == (sol.N + 1, 1) and sol.u.shape == (sol.N, 2)
    # Knee extensors lift the shank: during the 30 deg hold the muscle torque is negative.
    hold = (sol.t > 2.2) & (sol.t < 2.8)
    assert np.all(sol.tau_muscle[hold, 0] < -5.0)
    summary = sol.summary()
    assert summary["status"] == sol.status and summary["success"] is True


def test_failed_solve_is_a_solution_with_its_status(k1):
    sol = OfflineOptimizer(k1, 1.0, MS, IpoptOptions(max_iter=2)).solve()
    assert not sol.success
    assert "Maximum_Iterations" in sol.status
    assert sol.q.shape == (51, 1)


@pytest.mark.slow
def test_sqpmethod_agrees_with_ipopt_on_a_short_k1(k1):
    ip = OfflineOptimizer(k1, 1.0, MS, IpoptOptions()).solve()
    sq = OfflineOptimizer(k1, 1.0, MS, SqpOptions()).solve()
    assert sq.success, sq.status
    assert sq.objective == pytest.approx(ip.objective, rel=1e-5)


# -------------------------------------------------------------------------- validation


def test_weights_and_options_are_checked():
    assert weight_matrix(2.0, 3, "Wq").tolist() == (2 * np.eye(3)).tolist()
    with pytest.raises(ConfigError, match=r"Wq must be a float, \(3,\) or \(3, 3\)"):
        weight_matrix(np.ones((2, 2)), 3, "Wq")
    with pytest.raises(ConfigError, match="positive semi-definite"):
        tracking_cost(1, 1, Wq=-1.0)
    with pytest.raises(ConfigError, match="transcription must be one of"):
        TranscriptionOptions(scheme="shooting")
    with pytest.raises(ConfigError, match="degree"):
        TranscriptionOptions(scheme="collocation", degree=0)
    with pytest.raises(TypeError):
        IpoptOptions(maxiter=3)  # an unknown option is an error
    with pytest.raises(ConfigError, match="qpsol"):
        SqpOptions(qpsol="gurobi").casadi_options(None)

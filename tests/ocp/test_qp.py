"""The RTI's fast linearisation: one interval's Jacobian mapped over the horizon and
compiled, against the whole-horizon Jacobian; the compile cache and its fallbacks; the
tabulated reference window."""

from __future__ import annotations

import os
import stat

import casadi as ca
import numpy as np
import pytest
from helpers import linearisation_point as _point
from helpers import planning_transcription as _transcription

from emsmpc import codegen
from emsmpc.controllers.rti import RtiController
from emsmpc.errors import ConfigError
from emsmpc.ocp import problems
from emsmpc.ocp.qp import Linearisation, RtiQp, StageLinearisation

RELAXED = 10.0


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_stage_blocks_give_the_whole_horizon_qp(name):
    """Same g, condensed J, cost gradient and collocation map M to 1e-10 (measured ~1e-13):
    multiple shooting (K1) and collocation with eliminated states (L5)."""
    pb = problems.k1(N=5) if name == "K1" else problems.l5(N=4)
    tr = _transcription(pb)
    horizon = RtiQp(tr, linearisation="horizon")
    stages = RtiQp(tr)
    assert stages.linearisation is Linearisation.COMPILED
    assert horizon.linearisation is Linearisation.HORIZON
    w, P = _point(tr, pb)
    ga, Ja, qa, Ma = horizon.linearise(w, P)
    gb, Jb, qb, Mb = stages.linearise(w, P)
    np.testing.assert_allclose(gb, ga, rtol=0, atol=1e-10)
    np.testing.assert_allclose(Jb, Ja, rtol=0, atol=1e-10)
    np.testing.assert_allclose(qb, qa, rtol=0, atol=1e-10)
    np.testing.assert_allclose(Mb, Ma, rtol=0, atol=1e-10)
    assert np.abs(Ja).max() > 0.1 and np.abs(ga).max() > 1e-3  # not a trivial point
    if name == "L5":
        assert Ma.shape[1] == 2 * pb.model.nx  # Radau degree 2: eliminated states
    # ... and so the same step, whichever route linearised it.
    a, b = horizon.step(w, P), stages.step(w, P)
    assert a.success and b.success
    np.testing.assert_allclose(b.dw, a.dw, rtol=0, atol=1e-6)


def test_condensed_qp_gives_the_full_collocation_qp_step():
    """Eliminating the collocation states changes the QP's size, not its solution: the
    same step dw, collocation states included (recovered after the QP)."""
    pb = problems.l5(N=4)
    tr = _transcription(pb)
    tight = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200000, "polishing": True}
    full = RtiQp(tr, "osqp", condense=False, osqp_settings=tight)
    cond = RtiQp(tr, "osqp", condense=True, osqp_settings=tight)
    assert cond.n_v < full.n_v and tr.xc_idx is not None
    w, P = _point(tr, pb)
    a, b = full.step(w, P), cond.step(w, P)
    assert a.success and b.success
    np.testing.assert_allclose(b.dw, a.dw, atol=1e-5)
    assert np.abs(a.dw[tr.xc_idx]).max() > 1e-3  # the collocation states did move


def test_a_non_finite_linearisation_is_a_failed_step_that_says_so():
    pb = problems.k1(N=5)
    tr = _transcription(pb)
    qp = RtiQp(tr)
    w, P = _point(tr, pb)
    w[tr.x_idx[0, 2]] = np.nan
    step = qp.step(w, P)
    assert not step.success and not step.finite and step.status == "linearisation not finite"
    assert np.all(step.dw == 0.0)


def test_compiled_and_vm_stage_linearisations_agree():
    pb = problems.l5(N=3)
    tr = _transcription(pb)
    c, v = StageLinearisation(tr, "compiled"), StageLinearisation(tr, "vm")
    assert v.status == "vm"
    rng = np.random.default_rng(0)
    w = np.clip(rng.uniform(-1, 1, tr.n_w), tr.lbw, tr.ubw)
    P = rng.uniform(0, 1, tr.nlp["p"].shape[0])
    for a, b in zip(c(w, P), v(w, P), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_compile_cache_reuses_the_library(tmp_path, monkeypatch):
    monkeypatch.setenv("EMSMPC_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x", 3)
    f = ca.Function("emsmpc_test_square", [x], [x * x + ca.sin(x)])
    first = codegen.compiled(f)
    if codegen.c_compiler() is None:
        pytest.skip("no C compiler on this machine")  # the fallback is tested below
    assert first.status == "compiled" and first.library.parent == tmp_path
    again = codegen.compiled(f)
    assert again.status == "cached" and again.library == first.library
    val = np.array([0.3, -1.0, 2.0])
    for out in (first, again):
        np.testing.assert_allclose(np.asarray(out.function(val)).ravel(),
                                   val**2 + np.sin(val), rtol=1e-15)


def test_no_compiler_or_a_failing_compile_falls_back_to_the_vm(tmp_path, monkeypatch):
    monkeypatch.setenv("EMSMPC_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x")
    f = ca.Function("emsmpc_test_fallback", [x], [2 * x])
    monkeypatch.setenv("EMSMPC_NO_COMPILE", "1")
    off = codegen.compiled(f)
    assert off.status == "EMSMPC_NO_COMPILE set" and not off.is_compiled
    monkeypatch.delenv("EMSMPC_NO_COMPILE")
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 1\n")
    broken.chmod(broken.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("CC", str(broken))
    bad = codegen.compiled(f)
    assert bad.status.startswith("compile failed") and "internal error" in bad.status
    assert float(bad.function(3.0)) == 6.0  # the VM still gives the answer
    monkeypatch.delenv("CC")

    def no_dir():
        raise OSError("read-only file system")

    monkeypatch.setattr(codegen, "cache_dir", no_dir)
    assert codegen.compiled(f).status.startswith("no cache directory: read-only")
    monkeypatch.setattr(codegen, "c_compiler", lambda: None)
    assert codegen.compiled(f).status == "no C compiler"
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob("*.part"))


def test_rti_runs_in_the_vm_when_compiling_is_off(monkeypatch):
    monkeypatch.setenv("EMSMPC_NO_COMPILE", "1")
    pb = problems.k1(N=5)
    ctrl = RtiController(pb, deadline_s=RELAXED)
    assert ctrl.qp_problem.linearisation_status == "EMSMPC_NO_COMPILE set"
    assert ctrl.info["linearisation_status"] == "EMSMPC_NO_COMPILE set"
    x = pb.x0.copy()
    x[0] -= np.radians(2.0)
    plan = ctrl._plan(0.0, x, pb.model.p_nominal, np.zeros(pb.model.nu))
    assert plan.success and plan.u[0].max() > 0.05


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"linearisation": "jit"}, "linearisation must be one of"),
    ({"qp": "gurobi"}, "qp must be 'daqp', 'osqp', 'hpipm' or one of"),
    ({"drive": "current"}, "drive must be one of"),
])
def test_closed_options_are_refused_before_anything_is_built(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RtiController(problems.k1(N=3), **kwargs)


@pytest.mark.parametrize("name", ["K1", "L5"])
def test_tabulated_reference_window_is_the_reference(name):
    pb = problems.k1() if name == "K1" else problems.l5(N=3)
    ctrl = RtiController(pb, deadline_s=RELAXED)
    assert ctrl._ref_table is not None
    period = pb.reference.period
    for t in (0.0, pb.dt, period - pb.dt, period, 2 * period + 3 * pb.dt, 0.013):
        got = ctrl.reference_window(t)
        want = pb.reference(t + pb.dt * np.arange(ctrl.N + 1))[:2]
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_cache_dir_is_writable(tmp_path, monkeypatch):
    monkeypatch.setenv("EMSMPC_CACHE_DIR", str(tmp_path / "sub"))
    d = codegen.cache_dir()
    assert d == tmp_path / "sub" and os.access(d, os.W_OK)


def test_parameters_follow_the_layout_and_name_a_wrong_size():
    pb = problems.k1(N=3)
    tr = _transcription(pb)
    q, qd = np.full((4, 1), 0.5), np.full((4, 1), -0.2)
    P = tr.parameters(pb.x0, q, qd, np.array([0.1, 0.2]), pb.model.p_nominal)
    lay = tr.p_layout
    np.testing.assert_array_equal(P[lay["x0"]], pb.x0)
    np.testing.assert_array_equal(P[lay["qd_ref"]], -0.2)
    np.testing.assert_array_equal(P[lay["u_prev"]], [0.1, 0.2])
    np.testing.assert_array_equal(P[lay["p"]], pb.model.p_nominal)
    with pytest.raises(ConfigError, match="u_prev must have 2 entries, got 3"):
        tr.parameters(pb.x0, q, qd, np.zeros(3))
    with pytest.raises(ConfigError, match="x0 must have 4 entries"):
        tr.parameters(pb.x0[:3], q, qd)


def test_a_problem_name_that_is_no_identifier_still_builds():
    """CasADi Function names must be C identifiers; problem names are free text."""
    import dataclasses

    assert codegen.function_name("ipopt", "K1") == "ipopt_K1"
    assert codegen.function_name("x", "2 knees / test") == "x_2_knees_test"
    assert codegen.function_name("3d") == "f_3d"
    pb = dataclasses.replace(problems.k1(N=3), name="my knee / test 2")
    ctrl = RtiController(pb, deadline_s=RELAXED)
    assert ctrl.qp_problem._stage_lin.function.name().startswith("rti_stage_lin_my_knee_test_2")
    assert ctrl._init_solver is not None


def test_a_state_gradient_changes_the_qp_cost_it_is_added_to():
    """``x_gradient`` G (nx, N+1) adds G . dx to the QP's cost for one solve: the step
    with it minimises 1/2 dv'H dv + (q + G)'dv, the step without it minimises the cost
    without G (each beats the other on its own cost), a zero G changes nothing, and a
    positive G on an activation state lowers that activation along the plan."""
    pb = problems.k1(N=8)
    tr = _transcription(pb)
    tight = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}
    qp = RtiQp(tr, osqp_settings=tight)
    w, P = _point(tr, pb)
    prepared = qp.prepare(w, P)
    x0 = P[tr.p_layout["x0"]]
    a = pb.model.slices()["a"].start + pb.model.stimulated.index("knee_extensors")
    G = np.zeros((pb.model.nx, pb.N + 1))
    G[a] = 5.0
    plain = qp.feedback(prepared, x0)
    zero = qp.feedback(prepared, x0, x_gradient=np.zeros_like(G))
    pushed = qp.feedback(prepared, x0, x_gradient=G)
    assert plain.success and zero.success and pushed.success
    np.testing.assert_allclose(zero.dw, plain.dw, atol=1e-7)
    H = qp.structure.H.toarray()
    g_full = np.zeros(tr.n_w)
    g_full[tr.x_idx] = G
    g = g_full[qp.kept]

    def cost(dw, extra):
        dv = dw[qp.kept]
        return 0.5 * dv @ H @ dv + (prepared.q + extra) @ dv

    assert cost(pushed.dw, g) <= cost(plain.dw, g) - 1e-6
    assert cost(plain.dw, 0.0) <= cost(pushed.dw, 0.0) - 1e-6
    assert np.sum(pushed.dw[tr.x_idx[a]]) < np.sum(plain.dw[tr.x_idx[a]]) - 1e-3

"""The RTI step generated as C (emsmpc.embedded) against the Python controller.

The oracle is the Python RTI controller on the same closed loop: its QP (numpy and BLAS
condensing, DAQP's Python interface on the least-distance form) and the C step's
(CasADi-generated condensing, DAQP's C library on the dense QP) are built by different
code; their first controls must agree. The C step replays the inputs the Python loop
recorded (reference windows, state and disturbance estimates), so both plan from the
same data at every sample.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from helpers import linearisation_point

from emsmpc.controllers.comfort import ComfortSettings
from emsmpc.controllers.rti import RtiController
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.embedded.c_step import FLAGS, STATUS, CStep, build, route_defines
from emsmpc.embedded.libraries import libraries
from emsmpc.embedded.replay import Recorder, run_harness
from emsmpc.embedded.step_functions import StepFunctions
from emsmpc.errors import ConfigError
from emsmpc.ocp.problems import k1, l5
from emsmpc.sim.closed_loop import closed_loop

#: Intensity agreement of the two routes: DAQP's C library in the casadi wheel is an
#: older release than its Python package, and where a soft activation row is active the
#: two stop at different slacks.
U_TOL = 1e-4

#: The same for HPIPM's interior point at its default tolerance (1e-6 on the KKT
#: residuals): measured 1.1e-4 on L5, 3.4e-4 on K1; the stimulator's step is 1 mA,
#: 7.7e-3 of full scale.
IPM_U_TOL = 1e-3

#: Every (hpipm, lapack) the C step can link: the casadi wheel's builds are always there,
#: scipy-openblas32 is in the dev extra, acados's HPIPM only where its extra is installed.
LIBRARY_SETS = [("casadi", "casadi"), ("casadi", "scipy-openblas32"),
                ("acados", "casadi"), ("acados", "scipy-openblas32")]


def libs_or_skip(hpipm: str, lapack: str):
    try:
        return libraries(hpipm, lapack)
    except ConfigError as exc:  # names the extra to install
        pytest.skip(str(exc))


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


#: HPIPM's IPM converged tightly, for the tests of its QP's formulation (its default,
#: 1e-6, gives K1's step to 1.6e-4).
TIGHT_IPM = (*FLAGS, "-DEMSMPC_IPM_TOL=1e-10")


def qp_step_against_python(problem, libs=None, qp="auto", flags=FLAGS):
    """The C step's solution after one prepare and feedback at a point off the reference,
    and RtiQp's (numpy and BLAS condensing, DAQP's Python interface) at the same point:
    (C solution, Python solution, scale). ``libs``: what the C step links (default the
    build's choice); ``qp``: the feedback's QP solver; ``flags``: the compiler's."""
    ctrl = RtiController(problem)
    fns = StepFunctions(ctrl)
    built = build(fns, flags=flags, libs=libs, qp=qp)
    tr = ctrl.transcription
    w_sol, P0 = linearisation_point(tr, problem)
    lay, m, N = tr.p_layout, tr.problem.model, tr.N
    q_ref = P0[lay["q_ref"]].reshape(N + 1, m.nq)
    qd_ref = P0[lay["qd_ref"]].reshape(N + 1, m.nq)
    r_prev, p = P0[lay["u_prev"]], P0[lay["p"]]
    w = np.clip(tr.shift(w_sol)[0], tr.lbw, tr.ubw)
    x0 = tr.unpack(w)[0][0]
    rng = np.random.default_rng(5)
    x_hat = np.clip(x0 + 0.01 * rng.standard_normal(m.nx), problem.x_min, problem.x_max)
    p_hat = p + 0.01 * rng.standard_normal(p.size)
    qp = ctrl.qp_problem
    qp.reset()
    step = qp.feedback(qp.prepare(w, tr.parameters(x0, q_ref, qd_ref, r_prev, p)), x_hat,
                       p_hat)
    u_last = ctrl.to_stimulation(r_prev)  # the C step maps it back to r_prev
    c = CStep(built, fns.dims, w_sol, u_last)
    assert c.prepare(q_ref, qd_ref, p) == 0
    np.testing.assert_array_equal(c.w, w)  # the shifted, clipped linearisation point
    _, status = c.feedback(x_hat, p_hat)
    assert status == 0 and step.success
    out = c.solution
    c.close()
    return out, w + step.dw, np.abs(w + step.dw).max()


@pytest.mark.parametrize("hpipm, lapack", LIBRARY_SETS)
def test_c_step_solves_the_python_qp_k1(k1_problem, hpipm, lapack):
    """Multiple shooting (K1): HPIPM's condensing, LAPACK's least-distance form and
    DAQP's C library give RtiQp's step on the whole decision vector, with each build of
    HPIPM/BLASFEO and LAPACK."""
    got, ref, scale = qp_step_against_python(k1_problem, libs_or_skip(hpipm, lapack), "daqp")
    np.testing.assert_allclose(got, ref, atol=1e-10 * scale)  # measured 3e-14


@pytest.mark.parametrize("hpipm", ["casadi", "acados"])
def test_hpipm_ipm_solves_the_python_qp_k1(k1_problem, hpipm):
    """The other QP route: HPIPM's Riccati interior point on the partially condensed
    stage QP (soft activation bounds as slacks), converged tightly, gives the active-set
    solution of RtiQp on the whole decision vector."""
    got, ref, scale = qp_step_against_python(k1_problem, libs_or_skip(hpipm, "casadi"),
                                             "hpipm", TIGHT_IPM)
    np.testing.assert_allclose(got, ref, atol=1e-6 * scale)


@pytest.mark.parametrize("hpipm, lapack", LIBRARY_SETS)
def test_the_build_links_the_libraries_it_names(k1_problem, hpipm, lapack):
    """The library needs exactly the chosen builds: scipy-openblas32's prefixed routines
    (an unprefixed dgetrf_ would link, then bind to whatever LAPACK the process had),
    acados's or casadi's libhpipm."""
    libs = libs_or_skip(hpipm, lapack)
    built = build(StepFunctions(RtiController(k1_problem)), libs=libs, qp="daqp")
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(built.library)],
                               capture_output=True, text=True, check=True).stdout.split()
    lapack_calls = {"dpotrf_", "dtrtri_", "dtrmm_"}  # the least-distance form's (K1 has no
    # collocation states to eliminate)
    prefix = "scipy_" if lapack == "scipy-openblas32" else ""
    assert {prefix + f for f in lapack_calls} <= set(undefined)
    if prefix:
        assert not lapack_calls & set(undefined)
    ldd = subprocess.run(["ldd", str(built.library)], capture_output=True, text=True,
                         check=True).stdout
    hp = next(line for line in ldd.splitlines() if "libhpipm.so" in line)
    assert libs.hpipm_dir in hp
    assert ("libscipy_openblas" in ldd) == bool(prefix)
    assert ("libcasadi-tp-openblas" in ldd) == (not prefix)


@pytest.mark.slow
def test_c_step_solves_the_python_qp_l5(cores):
    """Collocation (L5: 40 collocation states per interval, eliminated by LAPACK's LU in C,
    recovered after the solve): the same step as RtiQp's on the whole decision vector, to
    the soft activation rows' slack: at this point a row is violated (by 8.6e-6 in C,
    1.3e-6 in Python), where the two DAQP releases' soft penalties differ (measured
    difference 1.9e-4)."""
    got, ref, scale = qp_step_against_python(l5(), qp="daqp")
    np.testing.assert_allclose(got, ref, atol=5e-4 * scale)


@pytest.mark.slow
def test_blasfeos_elimination_is_lapacks_l5(cores):
    """The collocation elimination by BLASFEO's LU (the route with a tuned BLASFEO),
    forced here on the casadi wheel's BLASFEO, against LAPACK's: the same step on the
    whole decision vector to rounding."""
    libs = libraries("casadi", "casadi")
    assert route_defines(libs) == ()
    lapack, _, scale = qp_step_against_python(l5(), libs, "daqp")
    blasfeo, _, _ = qp_step_against_python(l5(), libs, "daqp",
                                           (*FLAGS, "-DEMSMPC_ELIMINATE_BLASFEO"))
    np.testing.assert_allclose(blasfeo, lapack, rtol=0, atol=1e-10 * scale)
    assert not np.array_equal(blasfeo, lapack)  # two codes, not one build twice


@pytest.mark.slow
def test_hpipm_ipm_solves_the_python_qp_l5(cores):
    """L5 through HPIPM's IPM (8 blocks of 25 stages, slacks on the activation bounds):
    RtiQp's step to the soft rows' slack, as the DAQP route."""
    got, ref, scale = qp_step_against_python(l5(), qp="hpipm")
    np.testing.assert_allclose(got, ref, atol=5e-4 * scale)


@pytest.mark.parametrize("qp", ["daqp", "hpipm"])
def test_c_step_gives_the_python_controllers_stimulation(k1_step, qp):
    """Every sample of a 2 s K1 loop: the C step's stimulation is the Python controller's
    command within U_TOL (the interior point: IPM_U_TOL), and every sample solved."""
    _, fns, _, rec, trace = k1_step
    built = build(fns, qp=qp)
    u, status = replay(built, fns, rec)
    assert len(rec.samples) == trace.u.shape[0] == 100
    assert np.all(status == 0), [STATUS[int(s)] for s in set(status)]
    assert np.max(np.abs(u - trace.u)) < (U_TOL if qp == "daqp" else IPM_U_TOL)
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


def test_a_step_without_parameter_sensitivities(k1_step):
    """Built for the SQP, which prepares and solves with the same parameters (no dp
    columns in the stage Jacobians): with the preparation's parameters the same output
    as the full step, sample after sample; with others it refuses them and ramps down."""
    ctrl, fns, built, rec, _ = k1_step
    lean = StepFunctions(ctrl, p_sensitivity=False)
    assert lean.dims.nps == 0 and fns.dims.nps == fns.dims.np_ > 0
    assert lean.stage.size2_out("E") == fns.stage.size2_out("E") - fns.dims.np_
    full = CStep(built, fns.dims, rec.w_init)
    part = CStep(build(lean), lean.dims, rec.w_init)
    u_part = np.zeros(fns.dims.nu)
    for s in rec.samples[:30]:
        for c in (full, part):
            assert c.prepare(s["q_ref"], s["qd_ref"], s["p"]) == 0
        u_full, st_full = full.feedback(s["x_hat"], s["p"])
        u_part, st_part = part.feedback(s["x_hat"], s["p"])
        assert st_full == st_part == 0
        np.testing.assert_allclose(u_part, u_full, rtol=0, atol=1e-12)
    assert np.max(u_part) > 0.05
    s = next(s for s in rec.samples if np.any(s["p_hat"] != s["p"]))
    part.prepare(s["q_ref"], s["qd_ref"], s["p"])
    u_bad, st = part.feedback(s["x_hat"], s["p_hat"])
    assert STATUS[st] == "fallback: new parameters without sensitivities"
    np.testing.assert_allclose(u_bad, np.maximum(u_part - ctrl.safety.limits.ramp_rate, 0))
    full.close()
    part.close()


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


@pytest.mark.parametrize("qp", ["daqp", "hpipm"])
@pytest.mark.parametrize("hpipm, lapack", LIBRARY_SETS)
def test_the_hand_written_c_is_warning_free_c99(k1_step, hpipm, lapack, qp, tmp_path):
    """emsmpc_rti.c and the harness compile as strict C99 with -Wall -Wextra -Werror (the
    generated headers of a step; the libraries' headers as system headers), against
    each HPIPM's API and LAPACK's symbol names, with either QP solver: a missing
    prototype, an implicit declaration, an unused variable fail here, not on a target."""
    from emsmpc.codegen import c_compiler
    from emsmpc.embedded.c_step import write_sources

    libs = libs_or_skip(hpipm, lapack)
    write_sources(k1_step[1], tmp_path, qp=qp)
    system = [arg for inc in libs.include for arg in ("-isystem", inc)]
    for route in ((), ("-DEMSMPC_ELIMINATE_BLASFEO",)):  # the elimination by LAPACK, BLASFEO
        for name in ("emsmpc_rti.c", "emsmpc_harness.c"):
            run = subprocess.run(
                [c_compiler(), "-std=c99", "-DEMSMPC_TIMING", *libs.defines, *route,
                 "-Wall", "-Wextra", "-Werror", "-fsyntax-only", "-I", str(tmp_path),
                 *system, str(tmp_path / name)],
                capture_output=True, text=True)
            assert run.returncode == 0, run.stderr

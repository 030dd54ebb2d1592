"""Which HPIPM/BLASFEO and LAPACK the C step links (emsmpc.embedded.libraries).

The acados wheel's BLASFEO runs only on processors with the features it was built for:
these tests give the selection a fake acados install (headers and empty library files
in a temporary folder) and a fake processor, and check what it picks and refuses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from emsmpc.controllers.rti import RtiController
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.embedded import libraries as libmod
from emsmpc.embedded import loader
from emsmpc.embedded.c_step import CStep, build
from emsmpc.embedded.libraries import casadi_dir, libraries, loaded_hpipm
from emsmpc.embedded.step_functions import StepFunctions
from emsmpc.errors import ConfigError
from emsmpc.ocp.problems import k1

HASWELL = """#ifndef TARGET_X64_INTEL_HASWELL
#define TARGET_X64_INTEL_HASWELL
#endif
#ifndef TARGET_NEED_FEATURE_AVX2
#define TARGET_NEED_FEATURE_AVX2 1
#endif
#ifndef TARGET_NEED_FEATURE_FMA
#define TARGET_NEED_FEATURE_FMA 1
#endif
#ifndef TARGET_NEED_FEATURE_SSE3
/* #undef TARGET_NEED_FEATURE_SSE3 */
#endif
"""


@pytest.fixture
def fake_acados(tmp_path, monkeypatch):
    """An acados install with a Haswell BLASFEO and the newer HPIPM API (nsbx)."""
    root = tmp_path / "install"
    (root / "lib").mkdir(parents=True)
    hp, bf = root / "include" / "hpipm" / "include", root / "include" / "blasfeo" / "include"
    hp.mkdir(parents=True)
    bf.mkdir(parents=True)
    for lib in ("libhpipm.so", "libblasfeo.so"):
        (root / "lib" / lib).write_bytes(b"")
    (hp / "hpipm_d_cond.h").write_text("")
    (hp / "hpipm_d_ocp_qp_dim.h").write_text(
        "void d_ocp_qp_dim_set_nsbx(int stage, int value, struct d_ocp_qp_dim *dim);\n")
    (bf / "blasfeo_target.h").write_text(HASWELL)
    monkeypatch.setattr(libmod, "_acados_install", lambda: root)
    monkeypatch.setattr(libmod.platform, "machine", lambda: "x86_64")
    return root


def test_unknown_choices_name_the_field_and_the_choices():
    with pytest.raises(ConfigError, match=r"hpipm must be one of auto, casadi, acados"):
        libraries(hpipm="blasfeo")
    with pytest.raises(ConfigError, match=r"lapack must be one of .*scipy-openblas32"):
        libraries(lapack="mkl")


def test_casadi_builds_are_always_there():
    libs = libraries("casadi", "casadi")
    assert libs.hpipm_dir == str(casadi_dir()) and libs.defines == ()
    assert {"-lhpipm", "-lblasfeo", "-ldaqp", "-lcasadi-tp-openblas"} <= set(libs.link)


def test_acados_is_taken_on_a_processor_with_its_features(fake_acados, monkeypatch):
    monkeypatch.setattr(libmod, "_cpu_flags", lambda: {"sse2", "avx", "avx2", "fma"})
    libs = libraries(hpipm="auto", lapack="casadi")
    assert libs.hpipm == "acados" and "X64_INTEL_HASWELL" in libs.label
    assert libs.hpipm_dir == str(fake_acados / "lib")
    assert libs.include[:2] == (str(fake_acados / "include" / "hpipm" / "include"),
                                str(fake_acados / "include" / "blasfeo" / "include"))
    assert libs.include[-1] == str(casadi_dir() / "include")  # DAQP's headers
    assert "-DEMSMPC_HPIPM_SPLIT_SLACKS" in libs.defines
    assert str(fake_acados / "lib" / "libhpipm.so") in libs.link
    assert "-lhpipm" not in libs.link


def test_acados_is_refused_where_its_kernels_cannot_run(fake_acados, monkeypatch):
    """Without AVX2 the Haswell kernels would stop at an illegal instruction: "auto"
    falls back to casadi's, a named choice says which feature is missing."""
    monkeypatch.setattr(libmod, "_cpu_flags", lambda: {"sse2", "avx"})
    assert libraries(hpipm="auto").hpipm == "casadi"
    with pytest.raises(ConfigError, match=r"hpipm='acados'.*AVX2, FMA.*lacks"):
        libraries(hpipm="acados")
    monkeypatch.setattr(libmod, "_cpu_flags", lambda: None)  # no /proc/cpuinfo
    with pytest.raises(ConfigError, match="features are unknown"):
        libraries(hpipm="acados")
    monkeypatch.setattr(libmod, "_cpu_flags", lambda: {"avx2", "fma"})
    monkeypatch.setattr(libmod.platform, "machine", lambda: "aarch64")
    with pytest.raises(ConfigError, match="built for X64_INTEL_HASWELL, this is aarch64"):
        libraries(hpipm="acados")


def test_an_incomplete_acados_install_is_refused(fake_acados, monkeypatch):
    monkeypatch.setattr(libmod, "_cpu_flags", lambda: {"avx2", "fma"})
    (fake_acados / "lib" / "libblasfeo.so").unlink()
    with pytest.raises(ConfigError, match=r"lacks libblasfeo\.so"):
        libraries(hpipm="acados")


def test_the_older_hpipm_api_needs_no_define(fake_acados, monkeypatch):
    monkeypatch.setattr(libmod, "_cpu_flags", lambda: {"avx2", "fma"})
    (fake_acados / "include" / "hpipm" / "include" / "hpipm_d_ocp_qp_dim.h").write_text(
        "void d_ocp_qp_dim_set_ns(int stage, int value, struct d_ocp_qp_dim *dim);\n")
    assert "-DEMSMPC_HPIPM_SPLIT_SLACKS" not in libraries(hpipm="acados").defines


def test_scipy_openblas32_is_taken_with_its_symbol_prefix():
    pytest.importorskip("scipy_openblas32", reason="the tuned extra is not installed")
    libs = libraries(hpipm="casadi", lapack="auto")
    assert libs.lapack == "scipy-openblas32"
    assert "-DBLAS_SYMBOL_PREFIX=scipy_" in libs.defines
    assert "-lcasadi-tp-openblas" not in libs.link
    assert any(Path(a).name.startswith("libscipy_openblas") for a in libs.link)


def test_a_step_beside_another_hpipm_runs_in_its_own_namespace(monkeypatch):
    """Where another libhpipm.so than the step's is loaded (acados's peer, say), the step
    is loaded into a link-map namespace of its own (dlmopen), and computes there what it
    computes in the main one: the same stimulation and solution, bit for bit. A second
    step in that namespace (a lower ceiling, the same function names) runs its own
    functions, not the first one's."""
    problem = k1()
    ctrl = RtiController(problem)
    fns = StepFunctions(ctrl)
    casadi_libs = libraries("casadi", "casadi")
    built = build(fns, libs=casadi_libs)
    rng = np.random.default_rng(2)
    tr = ctrl.transcription
    q_ref, qd_ref = ctrl.reference_window(0.0)
    p = ctrl.problem.model.p_nominal
    x_hat = tr.unpack(ctrl.trajectory)[0][1] + 1e-3 * rng.standard_normal(fns.dims.nx)

    def one_sample(built=built):
        c = CStep(built, fns.dims, ctrl.trajectory)
        assert c.prepare(q_ref, qd_ref, p) == 0
        u, status = c.feedback(x_hat, p)
        out = (u, status, c.solution)
        c.close()
        return out

    main = one_sample()
    assert str(casadi_dir()) in loaded_hpipm()
    assert str(casadi_dir()) not in loader.namespaces()
    monkeypatch.setattr(loader, "loaded_hpipm", lambda: {"/opt/acados/lib"})
    own = one_sample()
    assert str(casadi_dir()) in loader.namespaces()
    assert main[1] == own[1] == 0 and np.any(main[0] > 0)
    np.testing.assert_array_equal(own[0], main[0])
    np.testing.assert_array_equal(own[2], main[2])
    m = problem.model
    low = SafetyLayer(SafetyLimits(u_max=0.1), m.stimulated, m.device, problem.q_min,
                      problem.q_max, m.free_joints)
    built_low = build(StepFunctions(RtiController(problem, safety=low)), libs=casadi_libs)
    u_low, status, _ = one_sample(built_low)
    assert status == 0 and main[0].max() > 0.2 and u_low.max() <= 0.1
    np.testing.assert_array_equal(one_sample()[0], main[0])


def test_auto_takes_the_ipm_only_with_a_tuned_blasfeo_on_a_large_qp():
    """By measurement: DAQP's feedback is 6x faster on K1's 50 condensed variables, HPIPM's
    IPM faster on L5's 250 with acados's BLASFEO, 2.4x slower with casadi's."""
    from dataclasses import replace
    from types import SimpleNamespace

    from emsmpc.embedded.c_step import qp_choice

    generic = libraries("casadi", "casadi")
    tuned = replace(generic, hpipm="acados")
    k1_dims, l5_dims = SimpleNamespace(n=50), SimpleNamespace(n=250)
    assert qp_choice("auto", generic, l5_dims) == "daqp"
    assert qp_choice("auto", tuned, k1_dims) == "daqp"
    assert qp_choice("auto", tuned, l5_dims) == "hpipm"
    assert qp_choice("hpipm", generic, k1_dims) == "hpipm"
    with pytest.raises(ConfigError, match="qp must be one of auto, daqp, hpipm"):
        qp_choice("osqp", generic, k1_dims)


def test_write_sources_checks_the_blocks(tmp_path):
    from emsmpc.embedded.c_step import write_sources

    fns = StepFunctions(RtiController(k1()))
    for blocks in (0, fns.dims.N + 1):
        with pytest.raises(ConfigError, match=rf"blocks must be in \[1, {fns.dims.N}\]"):
            write_sources(fns, tmp_path / "step", qp="hpipm", blocks=blocks)
    write_sources(fns, tmp_path / "step", qp="hpipm", blocks=5)
    dims = (tmp_path / "step" / "emsmpc_dims.h").read_text()
    assert "#define EMSMPC_QP_HPIPM 1" in dims and "#define EMSMPC_N2 5" in dims

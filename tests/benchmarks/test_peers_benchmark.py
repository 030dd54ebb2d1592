"""benchmarks/peers.py in quick mode: it runs do-mpc and the Opti peer for real (do-mpc is
in the dev extra), and acados when its extra is installed (else the run names it as
skipped), writes the expected cases with finite numbers, and the peers solve the same
horizon problem as emsmpc. No timing assertions."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: Each runs a benchmark script end to end (seconds to tens of seconds).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
CONTROLLERS = ("emsmpc RTI", "do-mpc", "Opti MS + Ipopt")
C_STEP = "emsmpc RTI, C step"  # emsmpc with its QP in the compiled C step
ACADOS = "acados RTI"


def _acados_module():
    spec = importlib.util.spec_from_file_location("_acados", ROOT / "benchmarks" / "_acados.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_acados_missing_is_named_with_the_fix(monkeypatch):
    """Without the extra the peer is skipped with the install command, not an error."""
    mod = _acados_module()
    monkeypatch.setattr(mod.importlib.util, "find_spec", lambda name: None)
    assert mod.package_dir() is None
    assert mod.missing_reason() == 'acados: not installed (pip install -e ".[acados]")'


def test_peers_quick(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "peers.py"), "--quick", "--out",
         str(tmp_path)],
        capture_output=True, text=True, timeout=900, env=env,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((tmp_path / "peers_quick.json").read_text())
    assert data["quick"] and data["versions"]["do_mpc"] != "not installed"
    assert data["machine"]["casadi"] and data["versions"]["casadi"]
    for name, nx, nu in (("K1", 4, 2), ("L5", 20, 10)):
        p = data["problems"][name]
        assert (p["nx"], p["nu"], p["N"], p["dt_s"]) == (nx, nu, 25, 0.02)

    rows = {(c["problem"], c["controller"]): c for c in data["cases"]}
    # quick mode: no Opti on L5 (its derivative build alone takes ~30 s)
    expected = ({(p, c) for p in ("K1", "L5") for c in (*CONTROLLERS, C_STEP)}
                - {("L5", CONTROLLERS[2])})
    acados = data["acados"]["available"]
    if acados:
        expected |= {("K1", ACADOS), ("L5", ACADOS)}
    else:
        assert data["acados"]["reason"].startswith("acados: "), data["acados"]
        md = (tmp_path / "peers_quick.md").read_text()
        assert data["acados"]["reason"] + ": skipped." in md
        assert "acados: " in res.stdout
    assert set(rows) == expected
    for key, c in rows.items():
        assert c["outcome"] == "completed", (key, c.get("error"), c.get("traceback_tail"))
        assert c["steps"] >= 2 and c["steps_after_warmup"] == c["steps"] - 1, key
        numbers = [c["build_s"], c["warmup_step_ms"], c["total_stimulation_s"],
                   c["rmse_deg_worst"], *c["rmse_deg"].values(), *c["step_ms"].values()]
        assert all(math.isfinite(v) for v in numbers), key
        assert 0 < c["step_ms"]["min"] <= c["step_ms"]["median"] <= c["step_ms"]["max"], key
        assert c["n_w"] > 0 and c["discretisation"], key
        if c["controller"] == ACADOS:
            assert sum(c["acados_status_counts"].values()) == c["steps"], key
            assert c["qp_iterations"]["max"] >= 1, key
            assert all(math.isfinite(v) for v in c["acados_time_tot_ms"].values()), key
            assert c["acados_time_qp_ms"]["median"] <= c["acados_time_tot_ms"]["median"], key
        elif c["controller"] not in ("emsmpc RTI", C_STEP):
            assert sum(c["ipopt_status_counts"].values()) == c["steps"], key
            assert c["ipopt_iterations"]["max"] >= 1, key
    # K1 is easy for every optimiser: all steps planned, none fell back.
    for ctrl in (*CONTROLLERS, C_STEP, *((ACADOS,) if acados else ())):
        assert rows[("K1", ctrl)]["fallbacks_by_reason"] == {}, ctrl
    assert rows[("K1", "do-mpc")]["discretisation"].startswith("radau collocation")

    heads = {(h["problem"], h["peer"]): h for h in data["headline"]}
    assert set(heads) == {k for k in expected if k[1] not in (CONTROLLERS[0], C_STEP)}
    for key, h in heads.items():
        assert math.isfinite(h["ratio_median_step"]) and h["ratio_median_step"] > 0, key
        assert h["c_step_controller"].startswith("RTI: one Gauss-Newton QP"), key
        assert 0 < h["c_step_median_step_ms_same_window"] < math.inf, key
        assert math.isfinite(h["c_step_rmse_deg_same_window_worst"]), key
        assert math.isfinite(h["peer_rmse_deg_worst"]), key
        assert math.isfinite(h["rti_rmse_deg_same_window_worst"]), key

    # Same problem: each peer's plan at the start state equals emsmpc's NLP solution on
    # the peer's discretisation.
    agree = {(a["problem"], a["peer"]): a for a in data["agreement"]}
    assert set(agree) == {("K1", "do-mpc"), ("K1", "Opti MS + Ipopt")} | (
        {("K1", ACADOS)} if acados else set())
    for key, a in agree.items():
        assert "error" not in a, (key, a)
        assert abs(a["rel_objective_diff"]) < 1e-5, key
        assert a["max_abs_plan_diff_r"] < 1e-4, key
    assert (tmp_path / "peers_quick.md").read_text().startswith("# emsmpc vs acados vs do-mpc")

"""The benchmark scripts run in quick mode so they cannot rot (no timing assertions)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import run_quick

#: Each runs a benchmark script end to end (seconds to tens of seconds).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def test_safety_step_quick(tmp_path):
    data = run_quick("safety_step", tmp_path)
    assert set(data["problems"]) == {"K1", "L5"}
    for r in data["problems"].values():
        assert r["step_ms"]["n"] == data["reps"] and r["step_ms"]["median"] > 0


def test_model_eval_quick(tmp_path):
    data = run_quick("model_eval", tmp_path)
    variants = {(v["solve_method"], v["bias_method"]) for v in data["variants"]}
    assert ("ldl", "rnea") in variants and ("ldl", "lagrange") in variants
    for v in data["variants"]:
        assert v["fd_us"]["vm"]["median"] > 0 and v["jacobian_us"]["vm"]["n"] > 0
    assert (tmp_path / "model_eval_quick.md").read_text().startswith("# Leg model")


def test_ode_eval_quick(tmp_path):
    data = run_quick("ode_eval", tmp_path)
    assert data["quick"] and data["machine"]["casadi"]
    rows = {r["problem"]: r for r in data["problems"]}
    assert set(rows) == {"K1", "L5", "L5 fatigue"}
    assert rows["L5 fatigue"]["nx"] > rows["L5"]["nx"] > rows["K1"]["nx"]
    for r in rows.values():
        numbers = [
            r["build_ms"]["problem_median"], r["build_ms"]["model_median"],
            r["build_ms"]["jacobian"], r["instructions"]["ode"], r["instructions"]["jacobian"],
            r["nodes"]["ode"], r["nodes"]["jacobian"], r["jacobian_nnz"],
            r["python_call_us"]["ode"]["median"], r["jacobian_over_ode"]["vm"],
        ]
        for key in ("ode_us", "jacobian_us"):
            numbers += [r[key]["vm"][s] for s in ("min", "median", "p90", "p99", "max")]
        assert all(math.isfinite(v) and v > 0 for v in numbers), r["problem"]
        assert r["jacobian_shape"] == [r["nx"], r["nx"] + r["nu"]]
        assert {"rel_tol", "max_rel_err", "agree"} <= set(r["c_vs_vm"])
        assert r["c_status"]
    assert (tmp_path / "ode_eval_quick.md").read_text().startswith("# Leg ODE")


def test_offline_solve_quick(tmp_path):
    data = run_quick("offline_solve", tmp_path)
    assert data["quick"] and data["machine"]["casadi"] and data["environment"]["OMP_NUM_THREADS"]
    assert data["substeps"]["K1"]["default_substeps"] >= 1
    cases = {(c["case"]["scheme"], c["case"]["solver"]): c for c in data["cases"]}
    assert set(cases) == {(s, v) for s in ("ms", "collocation") for v in ("ipopt", "fatrop")}
    for c in cases.values():
        assert c["outcome"] == "completed", (c["label"], c["outcome"], c.get("error"))
        numbers = [c["build_s"][k] for k in ("model", "transcription", "solver")]
        numbers += [c["cold_summary"]["time_s"][s] for s in ("min", "median", "max")]
        numbers += [c["warm"]["time_s"], *c["rmse_deg"].values()]
        assert all(math.isfinite(v) and v > 0 for v in numbers), c["label"]
        assert c["cold_summary"]["n"] == 1 and c["cold"][0]["iterations"] > 0
        assert c["cold_summary"]["success"] and c["warm"]["success"]
        assert c["reference"] and abs(c["agreement"]["rel_objective_diff"]) < 1e-6
        if c["case"]["solver"] == "ipopt":
            assert c["cold"][0]["ipopt_timing"]["OverallAlgorithm"]["wall"] > 0
    assert (tmp_path / "offline_solve_quick.md").read_text().startswith("# Offline OCP")


def test_mpc_step_quick(tmp_path):
    data = run_quick("mpc_step", tmp_path)
    rows = {(c["problem"], c["controller"]): c for c in data["cases"]}
    # the C step's QP solver as qp="auto" picks it for K1's 50 variables: always DAQP
    assert set(rows) == {("K1", "rti-daqp"), ("K1", "rti-osqp"), ("K1", "rti-hpipm"),
                         ("K1", "rti-c-daqp"), ("K1", "nmpc-fatrop"), ("K1", "nmpc-gn"),
                         ("K1", "nmpc-gn-c-daqp"), ("L5", "rti-daqp")}
    for c in rows.values():
        assert c["steps"] > 0 and 0 < c["solve_ms"]["median"] <= c["solve_ms"]["max"]
        assert all(math.isfinite(v) for v in c["rmse_deg"].values())
    assert rows[("L5", "rti-daqp")]["prep_ms"]["median"] > 0
    assert (tmp_path / "mpc_step_quick.md").read_text().startswith("# MPC step time")


def test_headline_from_the_mpc_step_results(tmp_path):
    """headline.py after mpc_step.py (quick): the plot and the table are written, and the
    missing peers run is named rather than failing."""
    run_quick("mpc_step", tmp_path)
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "headline.py"), "--quick",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    md = (tmp_path / "headline_quick.md").read_text()
    assert "peers.json missing" in md
    png = tmp_path / "headline_quick.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_phases_quick(tmp_path):
    data = run_quick("phases", tmp_path)
    assert set(data["problems"]) == {"K1", "L5"}
    for name, e in data["problems"].items():
        h = e["horizon"]
        for key in ("horizon_sx_vm", "stages_vm", "stages_compiled", "condense_from_stages"):
            assert 0 < h[key]["median"] <= h[key]["max"], (name, key)
        assert e["qp"]["condensed_warm_check5"]["solved"] == e["qp"]["condensed_warm_check5"]["qps"]
        assert e["loop"]["steps"] > 0 and math.isfinite(e["loop"]["rmse_deg_worst"])
    assert data["problems"]["L5"]["qp"]["full_qp_variables"] > data["problems"]["L5"]["qp"][
        "qp_variables"]
    assert (tmp_path / "phases_quick.md").read_text().startswith("# Phases of an RTI step")


def test_bench_command_lists_runs_and_refuses_unknown_scripts(tmp_path, capsys):
    from emsmpc.cli import BENCH_DEFAULT, main

    assert main(["bench", "--list"]) == 0
    listed = capsys.readouterr().out
    assert all(f"{name} (default)" in listed for name in BENCH_DEFAULT if name != "headline")
    assert main(["bench", "no_such_script"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err
    assert main(["bench", "headline", "--quick", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "headline_quick.md").exists()


def test_ik_rate_quick(tmp_path):
    data = run_quick("ik_rate", tmp_path)
    assert {"L5 solve (compiled)", "L5 frame (compiled)", "K1 frame (VM)"} <= set(data["ours"])
    for r in data["ours"].values():
        assert r["ms"]["median"] > 0 and r["ms"]["n"] == data["frames"] - 20
    assert (tmp_path / "ik_rate_quick.md").read_text().startswith("# IMU inverse kinematics")


def test_emg_rate_quick(tmp_path):
    data = run_quick("emg_rate", tmp_path)
    assert [r["block"] for r in data["blocks"]] == [1, 10, 40, 200]
    for r in data["blocks"]:
        assert r["call_ms"]["n"] > 0 and r["call_ms"]["median"] > 0
    assert data["offline_us_per_sample"] > 0
    assert (tmp_path / "emg_rate_quick.md").read_text().startswith("# Online EMG path")


def test_loop_quality_quick(tmp_path):
    data = run_quick("loop_quality", tmp_path)
    delays = {(r["plant_delay_s"], r["controller_delay_s"], r["estimation"]): r
              for r in data["delays"]}
    assert (0.1, 0.12, True) in delays and delays[(0.1, 0.12, True)]["delay_estimate_s"]
    cases = {r["case"] for r in data["comfort"]}
    assert len(cases) == 10 and all(math.isfinite(r["worst_rmse_deg"]) for r in data["comfort"])
    assert (tmp_path / "loop_quality_quick.md").read_text().startswith("# Closed-loop quality")


def test_runtime_loop_quick(tmp_path):
    data = run_quick("runtime_loop", tmp_path)
    assert [(r["problem"], r["source"]) for r in data["jitter"]] == [
        ("K1", "simulated plant"), ("K1", "replay"), ("L5", "replay")]
    for r in data["jitter"]:
        assert r["steps"] > 0 and r["out_of_profile"] == 0 and r["jitter_ms"]["median"] > 0
    assert data["soak"]["steps"] == 3000 and data["soak"]["out_of_profile"] == 0
    assert (tmp_path / "runtime_loop_quick.md").read_text().startswith("# The real-time runner")


def test_guardian_quick(tmp_path, cores):
    pytest.importorskip("pysciencemode")
    data = run_quick("guardian", tmp_path)
    rt = data["round_trip"]
    for key in ("heartbeat_ms", "simulated_guarded_ms", "rehastim2_guarded_ms",
                "rehastim2_guarded_50hz_ms"):
        assert rt[key]["median"] > 0 and rt[key]["n"] > 0
    assert data["kill"]["runs"] == 1 and data["kill"]["kill_to_stop_s"]["n"] == 1
    assert data["hang"]["last_update_to_stop_s"]["median"] >= 90.0  # ms, the heartbeat
    assert (tmp_path / "guardian_quick.md").read_text().startswith("# The guardian process")


def test_fault_soak_quick(tmp_path, cores):
    """One session of every fault class (the runner's death in a child process, through
    the guardian): nothing out of bounds, nothing after Stop, nothing escaping, every
    log complete, every session ended as its fault class should."""
    data = run_quick("fault_soak", tmp_path)
    s = data["soak"]
    assert {r["fault"] for r in s["rows"]} >= {"none", "nan", "device_timeout",
                                              "runner_restart"}
    assert s["sends_checked"] > 1000
    for key in ("out_of_bounds", "updates_after_stop", "exceptions_escaped",
                "logs_incomplete", "not_as_expected", "estimate_out_of_bounds"):
        assert s[key] == 0, (key, s[key])
    assert s["nan_sessions_one_reentry"] == s["nan_sessions"] >= 1
    assert s["kills_while_stimulating"] == s["kills"] == 1 and s["kills_without_stop"] == 0
    assert all(x is not None and x < 150.0 for x in s["kill_to_stop_ms"])
    assert (tmp_path / "fault_soak_quick.md").read_text().startswith("# Fault soak")


def test_c_step_quick(tmp_path):
    """The C-step benchmark builds K1's step against the casadi wheel's libraries and the
    tuned ones (scipy-openblas32 is in the dev extra), each with DAQP and with HPIPM's
    IPM, replays a short loop through the harness and reports every route's phases;
    each C build solved every sample, gave the same stimulation on every pass and agreed
    with the Python controller."""
    from emsmpc.embedded.libraries import libraries

    data = run_quick("c_step", tmp_path)
    (r,) = data["problems"]
    tuned = libraries()
    sets = ["casadi"] + ([] if (tuned.hpipm, tuned.lapack) == ("casadi", "casadi")
                         else ["tuned"])
    want = [f"{name} {qp}" for name in sets for qp in ("daqp", "hpipm")]
    assert [b["build"] for b in r["builds"]] == want
    assert r["problem"] == "K1" and r["samples"] == 10
    for b in r["builds"]:
        assert b["status_ok"] == r["samples"] and b["same_u_every_pass"]
        assert b["u_diff_max"] < 1e-4 and b["feedback_ms"]["median"] > 0
    assert r["python_feedback_ms"]["median"] > 0
    assert "C, tuned daqp" in (tmp_path / "c_step_quick.md").read_text() or sets == ["casadi"]
    assert (tmp_path / "c_step_quick.png").stat().st_size > 1000

"""``emsmpc simulate`` and ``emsmpc demo``, run the way a user runs them (short runs)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import HAVE_MPL, PNG_MAGIC, run_cli, strict_json

from emsmpc.io.closed_loop_files import read_trace_npz
from emsmpc.io.closed_loop_plots import PLOT_NAMES


def _check_outputs(out: Path, samples: int, nq: int, nu: int) -> dict:
    """The files exist with consistent shapes; returns metrics.json."""
    arrays = read_trace_npz(out / "trace.npz")
    fine = arrays["t"].size
    assert fine == 20 * samples + 1  # 1 kHz plant grid over 20 ms samples, plus t = 0
    for name in ("q", "qd", "q_ref"):
        assert arrays[name].shape == (fine, nq), name
    assert arrays["a"].shape == (fine, nu) and arrays["u_applied"].shape == (fine, nu)
    assert arrays["t_s"].shape == (samples,) and arrays["u"].shape == (samples, nu)
    assert arrays["q_meas"].shape == (samples, nq)
    for name in ("solve_time_s", "prep_time_s", "feedback_time_s", "status", "fallback"):
        assert arrays[name].shape == (samples,), name
    assert np.all((arrays["u"] >= 0.0) & (arrays["u"] <= 1.0))
    units = json.loads(str(arrays["units"]))
    assert units["q"] == "rad" and units["t"] == "s" and units["u"] == "1"
    assert units["solve_time_s"] == "s"

    metrics = strict_json(out / "metrics.json")
    assert metrics["steps"] == samples
    assert set(metrics["rmse_deg"]) == set(arrays["joint_names"].tolist())
    assert metrics["units"]["arrays"]["q"] == "rad"
    for key in ("median", "p99", "max"):
        assert metrics["solve_time_s"][key] > 0.0
    assert isinstance(metrics["fallbacks"], dict)
    assert sum(metrics["statuses"].values()) == samples
    assert metrics["deadline_s"] == pytest.approx(0.02)

    summary = (out / "summary.txt").read_text()
    assert "RMSE" in summary and "solve time (ms)" in summary and "fallbacks" in summary
    if HAVE_MPL:
        for name in PLOT_NAMES:
            data = (out / name).read_bytes()
            assert data[:8] == PNG_MAGIC and len(data) > 10_000, name
    return metrics


def test_simulate_k1_rti_writes_trace_metrics_summary_and_plots(tmp_path, capfd):
    out = tmp_path / "k1-rti"
    argv = ["simulate", "--problem", "k1", "--controller", "rti", "--duration", "1",
            "--out", str(out)]
    assert run_cli(argv) == 0
    stdout = capfd.readouterr().out
    assert "rti-daqp built in" in stdout
    assert "t =   1.0 / 1 s: solve" in stdout  # the progress line per simulated second
    assert "knee_flexion" in stdout and "deadline 20.00 ms" in stdout
    assert f"{out / 'metrics.json'} written" in stdout
    metrics = _check_outputs(out, samples=50, nq=1, nu=2)
    assert metrics["problem"] == "K1" and metrics["controller"] == "rti-daqp"
    assert metrics["noise"] == "nominal" and metrics["seed"] == 0
    assert metrics["qp"] == "daqp" and metrics["solver"] is None
    assert metrics["rmse_deg"]["knee_flexion"] >= 0.0
    assert metrics["prep_time_s"]["median"] > 0.0  # RTI reports its split
    # the printed summary is summary.txt
    assert (out / "summary.txt").read_text().strip() in stdout


@pytest.mark.slow
def test_simulate_quiet_imu_prints_only_summary_and_paths(tmp_path, capfd):
    out = tmp_path / "imu"
    assert run_cli(["simulate", "--noise", "imu", "--seed", "3", "--duration", "0.5", "--quiet",
                "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    assert "t = " not in stdout and "building" not in stdout
    assert "noise imu, seed 3" in stdout
    metrics = strict_json(out / "metrics.json")
    assert metrics["noise"] == "imu" and metrics["seed"] == 3 and metrics["steps"] == 25


@pytest.mark.slow
def test_simulate_k1_nmpc_tracks_or_reports_a_failed_run(tmp_path, capfd):
    """Converged NMPC on K1 takes about as long per solve as a sample on this kind of
    machine. Either its plans arrive in time and it tracks within 2 deg, or the run says
    it failed: exit code 1, a message, and the verdict in summary.txt and metrics.json.
    Late plans are still used (shifted by the samples they were late), so it must not
    collapse into ramp-downs with no stimulation either way."""
    out = tmp_path / "k1-nmpc"
    rc = run_cli(["simulate", "--controller", "nmpc", "--solver", "fatrop", "--duration", "2",
              "--out", str(out)])
    captured = capfd.readouterr()
    assert "nmpc-fatrop built in" in captured.out
    metrics = _check_outputs(out, samples=100, nq=1, nu=2)
    assert metrics["controller"] == "nmpc-fatrop" and metrics["solver"] == "fatrop"
    assert metrics["prep_time_s"]["max"] == 0.0  # no RTI split for NMPC
    summary = (out / "summary.txt").read_text()
    if metrics["verdict"] == "ok":
        assert rc == 0 and metrics["fallback_fraction"] <= 0.5
        assert metrics["rmse_deg"]["knee_flexion"] < 2.0
    else:
        assert rc == 1
        assert "FAILED RUN" in captured.err and "dominated by fallbacks" in captured.err
        assert summary.startswith("FAILED RUN: dominated by fallbacks")
        assert metrics["fallback_fraction"] > 0.5 and metrics["verdict_reasons"]
    assert metrics["total_stimulation_s"] > 0.1


def test_demo_runs_k1_rti_daqp(tmp_path, capfd):
    out = tmp_path / "demo"
    assert run_cli(["demo", "--duration", "1", "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    first = stdout.splitlines()[0]
    assert first.startswith("emsmpc demo: K1") and "RTI" in first and "DAQP" in first
    assert "controller rti-daqp, noise nominal" in stdout
    metrics = _check_outputs(out, samples=50, nq=1, nu=2)
    assert metrics["controller"] == "rti-daqp"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--controller", "mpc"], "invalid choice: 'mpc'"),
        (["simulate", "--noise", "loud"], "invalid choice: 'loud'"),
        (["simulate", "--qp", "nosuchqp", "--duration", "0.1"], "nosuchqp"),
        (["simulate", "--problem", "K9"], "--problem must be one of"),
        (["simulate", "--duration", "-1"], "--duration must be"),
        (["simulate", "--controller", "nmpc", "--qp", "osqp"], "--qp is for --controller rti"),
        (["simulate", "--solver", "ipopt"], "--solver is for --controller nmpc"),
        (["demo", "--duration", "nan"], "--duration must be"),
    ],
)
def test_simulate_bad_input_exits_2_with_a_message(argv, message, tmp_path, capfd):
    assert run_cli([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capfd.readouterr().err
    assert message in err


def test_simulate_takes_the_plant_delay_the_controller_delay_and_a_latency(tmp_path, capfd):
    out = tmp_path / "delay"
    assert run_cli(["simulate", "--delay", "0.05", "--controller-delay", "0.04", "--latency",
                    "0.005", "--duration", "1", "--quiet", "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    assert "delays (ms): plant 50.0, compensated by the controller 40.0" in stdout
    assert "measurement to command (ms): median" in stdout
    metrics = strict_json(out / "metrics.json")
    assert metrics["plant_delay_s"] == pytest.approx(0.05)
    assert metrics["controller_info"]["delay_s"] == pytest.approx(0.04)
    assert metrics["applied_latency_s"]["median"] == pytest.approx(0.005)
    assert metrics["latency_s"]["median"] > 0


def test_simulate_estimates_the_delay_and_reports_how_bearable_it_was(tmp_path, capfd):
    """--delay-estimation reports the estimate (summary, metrics.json, trace.npz);
    --reciprocal and --coactivation show in the comfort line; the hold is the default."""
    out = tmp_path / "est"
    assert run_cli(["simulate", "--delay", "0.05", "--controller-delay", "0.06",
                    "--delay-estimation", "--reciprocal", "--coactivation", "300",
                    "--duration", "2", "--quiet", "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    assert "estimated online from 60.0:" in stdout
    assert ("comfort: piecewise recruitment curve; channels held at threshold for 2 s "
            "after their last use; reciprocal inhibition; co-activation cost 300") in stdout
    metrics = strict_json(out / "metrics.json")
    est = metrics["delay_estimate_s"]
    assert est["configured"] == pytest.approx(0.06)
    assert 0.036 <= est["final"] <= 0.084  # within the candidates 0.6-1.4 x 60 ms
    with np.load(out / "trace.npz") as z:
        assert z["delay_estimate_s"][0] == pytest.approx(0.06)
    assert run_cli(["simulate", "--controller", "nmpc", "--reciprocal", "--duration", "1",
                    "--out", str(tmp_path / "n")]) == 2
    assert "--reciprocal is for --controller rti" in capfd.readouterr().err
    assert run_cli(["simulate", "--controller", "nmpc", "--coactivation", "10",
                    "--duration", "1", "--out", str(tmp_path / "n")]) == 2
    assert "--coactivation is for --controller rti" in capfd.readouterr().err
    assert run_cli(["simulate", "--coactivation", "-1", "--duration", "1",
                    "--out", str(tmp_path / "n")]) == 2
    assert "coactivation" in capfd.readouterr().err


def test_simulate_with_a_helping_subject_measured_by_emg(tmp_path, capfd):
    out = tmp_path / "vol"
    assert run_cli(["simulate", "--volitional", "knee_extensors:0.1", "--emg", "--duration",
                    "2", "--quiet", "--out", str(out)]) == 0
    assert "the subject's own activation: knee_extensors mean" in capfd.readouterr().out
    vol = strict_json(out / "metrics.json")["volitional"]["knee_extensors"]
    assert 0 < vol["mean"] <= 0.1 and vol["emg_rms_error"] < 0.05
    with np.load(out / "trace.npz") as z:
        assert z["a_vol"].shape == z["volitional_measured"].shape == (100, 2)
    for bad, message in ((["--volitional", "knee_extensors"], "--volitional must be"),
                         (["--volitional", "knee_extensors:lots"], "--volitional level"),
                         (["--volitional", "hip_flexors:0.1"], "is not stimulated in K1")):
        assert run_cli(["simulate", "--duration", "1", "--out", str(tmp_path / "b"),
                        *bad]) == 2
        assert message in capfd.readouterr().err


@pytest.mark.parametrize(("argv", "message"), [
    (["--latency", "soon"], "--latency must be a number of seconds >= 0 or 'measured'"),
    (["--delay", "0.5"], "--delay must be a finite number in [0, 0.25] s"),
    (["--controller-delay", "-0.1"], "--controller-delay must be a finite number in [0, 0.25]"),
])
def test_simulate_bad_delay_options(tmp_path, capfd, argv, message):
    assert run_cli(["simulate", "--duration", "1", "--out", str(tmp_path / "o"), *argv]) == 2
    assert message in capfd.readouterr().err

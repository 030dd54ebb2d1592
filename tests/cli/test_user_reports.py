"""What a new user hit on the command line, one test each: clean one-line errors instead
of tracebacks, one duration rule, subject and exercise files on every command, the knee
sign of OpenSim files, and runs that say how their linearisation ran."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROOT, run_cli

from emsmpc.io.opensim import KNEE_SIGN_GAIT2392, detect_knee_sign

EXAMPLES = ROOT / "examples"




def _gait2392_knee(path, knee_deg=(-90.0, -60.0, -40.0, -60.0, -90.0)):
    """A knee-only OpenSim file written with gait2392's sign (knee flexion negative)."""
    rows = [f"{0.5 * i:.2f}\t{v:.3f}" for i, v in enumerate(knee_deg)]
    path.write_text("gait2392_knee\nversion=1\ninDegrees=yes\nendheader\n"
                    "time\tknee_angle_r\n" + "\n".join(rows) + "\n")
    return path


# -------------------------------------------------------------- one-line errors


@pytest.mark.parametrize(("argv", "message"), [
    (["simulate", "--duration", "1e9"],
     "--duration must be at most 3600 s (a run keeps its plant trajectory"),
    (["simulate", "--seed", "-1", "--duration", "1"], "--seed must be an integer >= 0, got -1"),
    (["simulate", "--duration", "0.001"], "--duration must be at least one sample (0.02 s)"),
    (["optimize", "--problem", "K1", "--duration", "0.001"],
     "--duration must be at least one sample (0.02 s)"),
    (["optimize", "--problem", "K1", "--duration", "1e9"], "--duration must be at most 300 s"),
    (["demo", "--duration", "-1"], "--duration must be a finite number > 0 s"),
])
def test_bad_numbers_are_one_line_errors_with_one_rule(argv, message, tmp_path, capsys):
    assert run_cli([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_duration_between_samples_is_rounded_the_same_way_and_said(tmp_path, capsys):
    assert run_cli(["optimize", "--problem", "K1", "--duration", "0.05", "--quiet",
                "--out", str(tmp_path / "o")]) == 0
    assert "--duration 0.05 s rounded to 2 samples = 0.04 s" in capsys.readouterr().out
    assert run_cli(["simulate", "--duration", "0.05", "--out", str(tmp_path / "s")]) == 0
    assert "--duration 0.05 s rounded to 2 samples = 0.04 s" in capsys.readouterr().out


def test_a_closed_pipe_ends_quietly():
    """``emsmpc model | head`` with the reader gone before the output is written."""
    proc = subprocess.Popen([sys.executable, "-m", "emsmpc.cli", "model"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait() == 1
    assert "Traceback" not in err and "BrokenPipeError" not in err


# -------------------------------------------------------------- files on every command


@pytest.mark.slow
def test_simulate_and_demo_take_a_subject_and_an_exercise(tmp_path, capsys):
    exercise = EXAMPLES / "exercises" / "knee_extension.csv"
    subject = EXAMPLES / "subjects" / "example_female.toml"
    out = tmp_path / "sim"
    assert run_cli(["simulate", "--exercise", str(exercise), "--subject", str(subject),
                "--duration", "1", "--quiet", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["exercise_file"] == str(exercise)
    assert metrics["subject_file"] == str(subject)
    assert "knee_extension.csv" in metrics["description"]
    assert run_cli(["demo", "--exercise", str(exercise), "--subject", str(subject),
                "--duration", "0.4", "--out", str(tmp_path / "demo")]) == 0
    demo = json.loads((tmp_path / "demo" / "metrics.json").read_text())
    assert demo["exercise_file"] == str(exercise) and demo["subject_file"] == str(subject)


def test_a_gait2392_knee_is_detected_and_says_which_sign_it_used(tmp_path, capsys):
    mot = _gait2392_knee(tmp_path / "knee.mot")
    sign, why = detect_knee_sign(mot)
    assert sign == KNEE_SIGN_GAIT2392 and "gait2392" in why
    assert run_cli(["check", "--problem", "K1", "--exercise", str(mot),
                "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "knee sign -1" in out and "gait2392" in out and "--knee-sign overrides" in out
    report = json.loads((tmp_path / "c" / "reachability.json").read_text())
    knee = np.degrees(np.asarray(report["series"]["q_rad"], float)).ravel()
    assert abs(knee[0] - 90.0) < 1e-6 and knee.min() > 39.0  # read as flexion


def test_the_knee_sign_can_be_forced_and_a_wrong_one_is_refused(tmp_path, capsys):
    mot = _gait2392_knee(tmp_path / "knee.mot")
    assert run_cli(["check", "--problem", "K1", "--exercise", str(mot), "--knee-sign", "-1",
                "--out", str(tmp_path / "c")]) == 0
    assert run_cli(["check", "--problem", "K1", "--exercise", str(mot), "--knee-sign", "1",
                "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "hyperextension" in err and "knee_sign=-1 (gait2392)" in err
    csv = EXAMPLES / "exercises" / "knee_extension.csv"
    assert run_cli(["check", "--problem", "K1", "--exercise", str(csv), "--knee-sign", "-1",
                "--out", str(tmp_path / "c")]) == 2
    assert "--knee-sign is for OpenSim .mot/.sto files" in capsys.readouterr().err


# -------------------------------------------------------------- how the run ran


@pytest.mark.slow
def test_a_run_in_the_vm_says_so_in_the_summary_and_metrics(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EMSMPC_NO_COMPILE", "1")
    out = tmp_path / "vm"
    assert run_cli(["simulate", "--duration", "0.4", "--quiet", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    summary = (out / "summary.txt").read_text()
    assert "linearisation: CasADi's virtual machine (EMSMPC_NO_COMPILE set)" in summary
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller_info"]["linearisation_status"] == "EMSMPC_NO_COMPILE set"
    assert metrics["controller_info"]["compile_fell_back"] is True
    assert any("virtual machine" in n for n in metrics["notes"])
    assert metrics["verdict_reasons"] == []
    assert metrics["verdict"] == "ok"  # slower, but the run itself is fine
    assert "runs in CasADi's virtual machine (EMSMPC_NO_COMPILE set)" in captured.err


@pytest.mark.slow
def test_the_first_compile_is_announced(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EMSMPC_CACHE_DIR", str(tmp_path / "cache"))
    from emsmpc import codegen

    if codegen.c_compiler() is None:
        pytest.skip("no C compiler: the VM case is tested above")
    out = tmp_path / "c"
    assert run_cli(["simulate", "--duration", "0.2", "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "emsmpc: compiling rti_stage_lin_k1 to C" in err and "compiled rti_stage_lin" in err
    summary = (out / "summary.txt").read_text()
    assert "linearisation: generated C, compiled for this run" in summary
    info = json.loads((out / "metrics.json").read_text())["controller_info"]
    assert info["linearisation_status"] == "compiled" and info["compile_fell_back"] is False

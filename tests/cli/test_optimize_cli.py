"""``emsmpc optimize`` (and ``emsmpc check --exercise``), run the way a user runs them.

Kept short: K1 over 1 s (N = 50), L5 over 0.3 s (N = 15). The solvers print through the
C library's stdout, so the iteration table is read with capfd.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import HAVE_MPL, PNG_MAGIC, strict_json

from emsmpc.cli import main
from emsmpc.io.solution_files import read_solution_npz, write_solution
from emsmpc.io.solution_plots import PLOT_NAMES, plot_solution
from emsmpc.ocp import problems
from emsmpc.ocp.offline import OfflineOptimizer

ROOT = Path(__file__).resolve().parents[2]
KNEE_CSV = ROOT / "examples" / "exercises" / "knee_extension.csv"




def _check_outputs(out: Path, N: int, nq: int, nu: int, nx: int) -> dict:
    """The files exist with the right shapes; returns summary.json."""
    arrays = read_solution_npz(out / "solution.npz")
    assert arrays["t"].shape == (N + 1,)
    for name in ("q", "qd", "q_ref", "qd_ref", "tau_muscle", "tau_passive", "tau_seat"):
        assert arrays[name].shape == (N + 1, nq), name
    assert arrays["x"].shape == (N + 1, nx)
    assert arrays["a"].shape == (N + 1, nu)
    assert arrays["u"].shape == (N, nu)
    assert arrays["q_min"].shape == (nq,) and arrays["q_max"].shape == (nq,)
    assert arrays["x_names"].shape == (nx,) and arrays["joint_names"].shape == (nq,)
    assert "fit" not in arrays  # no fatigue in the default problems
    units = json.loads(str(arrays["units"]))
    assert units["q"] == "rad" and units["qd"] == "rad/s" and units["t"] == "s"
    assert units["u"] == "1" and units["a"] == "1" and units["tau_muscle"] == "N m"
    np.testing.assert_allclose(arrays["q"], arrays["x"][:, :nq])
    np.testing.assert_allclose(np.diff(arrays["t"]), 0.02)
    assert np.all((arrays["u"] >= -1e-6) & (arrays["u"] <= 1 + 1e-6))

    summary = strict_json(out / "summary.json")
    assert isinstance(summary["success"], bool) and summary["status"]
    assert summary["N"] == N
    assert set(summary["rmse_deg"]) == set(arrays["joint_names"].tolist())
    assert summary["units"]["arrays"]["q"] == "rad"
    assert summary["units"]["arrays"]["tau_seat"] == "N m"
    assert summary["description"].startswith(summary["problem"])
    if HAVE_MPL:
        for name in PLOT_NAMES:
            data = (out / name).read_bytes()
            assert data[:8] == PNG_MAGIC and len(data) > 10_000, name
    return summary


def test_optimize_k1_shows_ipopt_iterations_and_writes_files(tmp_path, capfd):
    out = tmp_path / "k1"
    assert main(["optimize", "--problem", "K1", "--duration", "1.0", "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    # progress: Ipopt's iteration table with objective and constraint violation
    assert "iter    objective    inf_pr" in stdout and "EXIT: Optimal Solution Found" in stdout
    assert "transcription ms, solver ipopt" in stdout and "N = 50" in stdout
    assert "K1 ms / ipopt: Solve_Succeeded (success)" in stdout  # solution.text()
    assert f"{out / 'summary.json'} written" in stdout and "exit code 0" in stdout
    summary = _check_outputs(out, N=50, nq=1, nu=2, nx=4)
    assert summary["success"] is True and summary["solver"] == "ipopt"
    assert summary["transcription"] == "ms"
    assert summary["rmse_deg"]["knee_flexion"] < 1.0
    assert summary["duration_s"] == pytest.approx(1.0)


@pytest.mark.slow
def test_optimize_l5_defaults_to_collocation_and_ipopt(tmp_path, capfd):
    out = tmp_path / "l5"
    assert main(["optimize", "--problem", "l5", "--duration", "0.3", "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    assert "inf_pr" in stdout
    assert "transcription collocation, solver ipopt" in stdout
    summary = _check_outputs(out, N=15, nq=5, nu=10, nx=20)
    assert summary["problem"] == "L5" and summary["success"] is True
    assert summary["solver"] == "ipopt" and summary["transcription"] == "collocation"
    assert max(summary["rmse_deg"].values()) < 1.0


@pytest.mark.slow
def test_optimize_quiet_k1_with_exercise_file(tmp_path, capfd):
    out = tmp_path / "ex"
    argv = ["optimize", "--problem", "K1", "--exercise", str(KNEE_CSV), "--duration", "1.0",
            "--out", str(out), "--quiet"]
    assert main(argv) == 0
    stdout = capfd.readouterr().out
    assert "inf_pr" not in stdout and "Ipopt" not in stdout  # --quiet
    assert "knee_extension.csv" in stdout
    summary = _check_outputs(out, N=50, nq=1, nu=2, nx=4)
    assert summary["exercise_file"] == str(KNEE_CSV)
    assert "knee_extension.csv" in summary["description"]
    q_ref = read_solution_npz(out / "solution.npz")["q_ref"]
    # the file's exercise: 90 deg held for the first 0.5 s, then the knee extends
    np.testing.assert_allclose(np.degrees(q_ref[:20, 0]), 90.0, atol=1e-3)
    assert np.degrees(q_ref[-1, 0]) == pytest.approx(84.824219, abs=1e-6)  # t = 1.0 row


@pytest.mark.slow
def test_optimize_failed_solve_exits_1_and_still_writes_files(tmp_path, capfd, monkeypatch):
    from emsmpc.ocp import solvers

    real = solvers.solver_options
    monkeypatch.setattr(solvers, "solver_options", lambda name, **kw: real(name, max_iter=3))
    out = tmp_path / "fail"
    argv = ["optimize", "--problem", "K1", "--duration", "0.4", "--out", str(out), "--quiet"]
    assert main(argv) == 1
    stdout = capfd.readouterr().out
    assert "Maximum_Iterations_Exceeded (FAILED)" in stdout and "exit code 1" in stdout
    summary = _check_outputs(out, N=20, nq=1, nu=2, nx=4)
    assert summary["success"] is False and summary["status"] == "Maximum_Iterations_Exceeded"


def _csv(tmp_path: Path, knee_deg: tuple[float, ...]) -> Path:
    f = tmp_path / "knee.csv"
    rows = "\n".join(f"{0.5 * i:.1f},{v}" for i, v in enumerate(knee_deg))
    f.write_text("time_s,knee_flexion_deg\n" + rows + "\n")
    return f


@pytest.mark.parametrize("command", ["optimize", "check"])
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--problem", "K9"], "--problem must be one of ['K1', 'L5'], got 'K9'"),
        (["--problem", "K1", "--exercise", "missing.csv"], "--exercise missing.csv for K1"),
        (["--problem", "K1", "--exercise", "{rom}"], "range of motion"),
        (["--problem", "L5", "--exercise", "{rom}"], "for L5 (free joints"),
        (["--problem", "K1", "--subject", "missing.toml"], "missing.toml"),
    ],
)
def test_bad_input_exits_2_with_a_message_naming_the_problem(
    command, argv, message, tmp_path, capsys
):
    rom = _csv(tmp_path, (90.0, 120.0, 160.0, 90.0))  # knee 160 deg: beyond 150
    argv = [a.replace("{rom}", str(rom)) for a in argv]
    out = tmp_path / "o"
    assert main([command, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"emsmpc {command}: error:") and message in err
    if str(rom) in argv:
        assert "knee_flexion" in err
    assert not out.exists()


def test_out_of_rom_message_names_joint_time_and_bound(tmp_path, capsys):
    rom = _csv(tmp_path, (90.0, 120.0, 160.0, 90.0))
    assert main(["optimize", "--problem", "K1", "--exercise", str(rom)]) == 2
    err = capsys.readouterr().err
    assert "for K1 (free joints ['knee_flexion'])" in err
    assert "above its range of motion at t = " in err and "150.00 deg" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--duration", "-1"], "--duration must be a finite number > 0 s, got -1.0"),
        (["--duration", "nan"], "--duration must be a finite number > 0 s, got nan"),
    ],
)
def test_optimize_bad_duration_exits_2(argv, message, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["optimize", "--problem", "K1", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_optimize_out_not_a_directory_exits_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["optimize", "--problem", "K1", "--out", str(f)]) == 2
    assert "is not a writable directory" in capsys.readouterr().err


def test_optimize_bad_choice_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["optimize", "--problem", "K1", "--solver", "snopt"])
    assert exc.value.code == 2
    assert "invalid choice: 'snopt'" in capsys.readouterr().err


def test_optimize_help_names_the_defaults(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["optimize", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for phrase in ("--duration 11.5", "against fatrop's 5.5 s", "collocation for L5",
                   "Default: ipopt", "30 RK4 substeps", "--quiet"):
        assert phrase in text, phrase


def test_check_with_exercise_file(tmp_path, capsys):
    out = tmp_path / "check"
    argv = ["check", "--problem", "K1", "--exercise", str(KNEE_CSV), "--out", str(out)]
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    assert "knee_extension.csv" in stdout and "verdict: reachable" in stdout
    d = json.loads((out / "reachability.json").read_text())
    assert d["problem"] == "K1" and d["reachable"] is True
    # the file's deepest extension is 40 deg (the built-in exercise goes to 30)
    assert d["joints"][0]["q_deg"] == pytest.approx(40.0, abs=0.5)


# ----------------------------------------------------------------- the io functions


@pytest.fixture(scope="module")
def k1_solution():
    return OfflineOptimizer(problems.k1(), 0.2).solve()


def test_write_solution_round_trip(tmp_path, k1_solution):
    paths = write_solution(k1_solution, tmp_path / "a" / "b", description="K1: test",
                           extra={"note": "x"})
    assert set(paths) == {"npz", "summary"} and all(p.exists() for p in paths.values())
    arrays = read_solution_npz(paths["npz"])
    for name in ("t", "x", "u", "q", "qd", "a", "q_ref", "tau_muscle", "w", "lam_g"):
        np.testing.assert_array_equal(arrays[name], getattr(k1_solution, name))
    assert tuple(arrays["group_names"]) == k1_solution.group_names
    assert tuple(arrays["x_names"]) == problems.k1().model.x_names
    d = strict_json(paths["summary"])
    assert d["note"] == "x" and d["description"] == "K1: test"
    assert d["rmse_deg"] == pytest.approx(k1_solution.rmse_deg())


def test_summary_of_a_nan_objective_isstrict_json(tmp_path, k1_solution):
    from dataclasses import replace

    bad = replace(k1_solution, objective=float("nan"), success=False, status="exception: x")
    d = strict_json(write_solution(bad, tmp_path)["summary"])
    assert d["objective"] is None and d["success"] is False


@pytest.mark.slow
def test_plots_are_pngs(tmp_path, k1_solution):
    pytest.importorskip("matplotlib")
    paths = plot_solution(k1_solution, tmp_path / "p", description="K1: test")
    assert [p.name for p in paths] == list(PLOT_NAMES)
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC


def test_plots_without_matplotlib_say_how_to_get_it(tmp_path, k1_solution, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ModuleNotFoundError, match=r"emsmpc\[plots\]"):
        plot_solution(k1_solution, tmp_path / "p")
    assert not (tmp_path / "p").exists()


@pytest.mark.slow
def test_optimize_default_out_dir(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["optimize", "--problem", "k1", "--duration", "0.2", "--quiet"]) == 0
    out = tmp_path / "emsmpc-out" / "optimize-K1"
    assert (out / "summary.json").exists() and (out / "solution.npz").exists()
    assert "emsmpc-out/optimize-K1/solution.npz written" in capsys.readouterr().out

"""The static reachability check, against docs/problems.md and independent oracles.

Numbers of docs/problems.md: K1 at 30 deg needs about 20 N m against 68 (plant 54);
at 10 deg 11 N m of gravity plus 27 N m of passive moment against 34 (plant 27): not
reachable. L5: reachable with the seat as a support; dorsiflexion with the knee near
straight is not (the stretched calf's passive moment, about 15 N m at 15 deg, exceeds
the dorsiflexors' capacity); -10 deg rotation with 20 deg abduction drives the thigh
20 mm into the seat. Oracles: the model's own ODE (the need, applied as a torque,
reproduces the reference acceleration) and the model's own muscle torque at full
activation (the capacity).
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys

import numpy as np
import pytest

from emsmpc.cli import main
from emsmpc.errors import ConfigError
from emsmpc.io.reachability_report import (
    plot_reachability,
    reachability_text,
    write_reachability_json,
)
from emsmpc.io.subject_files import load_subject
from emsmpc.models.muscle import muscle_group
from emsmpc.ocp import problems
from emsmpc.ocp.reachability import ReachabilityReport, check_reachability

#: Dorsiflexion 15 deg with the knee near straight (10 deg), and back.
DORSIFLEXION_KNEE_STRAIGHT = (((90, 0, 0, 10, 15), 3.0, 1.0), ((90, 0, 0, 90, 0), 3.0, 0.0))
SUBJECT = (
    '[subject]\nname = "{name}"\nbody_mass_kg = 75.0\nheight_m = 1.75\nsex = "male"\n\n'
)


@pytest.fixture(scope="module")
def k1_report(k1) -> ReachabilityReport:
    return check_reachability(k1)


@pytest.fixture(scope="module")
def k1_10_report() -> ReachabilityReport:
    return check_reachability(problems.k1(knee_target_deg=10))


@pytest.fixture(scope="module")
def l5_report(l5) -> ReachabilityReport:
    return check_reachability(l5)


def _hold(report: ReachabilityReport, t0: float, t1: float) -> np.ndarray:
    t = report.series.t
    return (t >= t0 - 1e-9) & (t <= t1 + 1e-9)


# -------------------------------------------------------------------------------- K1


def test_k1_is_reachable_with_the_numbers_at_the_30_deg_hold(k1_report):
    r = k1_report
    assert r.reachable and r.reachable_nominal
    assert r.strength_scale == pytest.approx(0.8)  # the plant's, by default
    knee = r.joint("knee_flexion")
    assert knee.groups == ("knee_flexors", "knee_extensors")
    # The worst point is the hold at 30 deg (2 s up, 1 s hold).
    assert 2.0 - 1e-9 <= knee.time <= 3.0 + 1e-9
    assert knee.q_deg == pytest.approx(30.0, abs=0.1)
    assert knee.tau_required < 0  # extension: the quadriceps
    assert abs(knee.tau_required) == pytest.approx(20.0, abs=2.0)
    assert knee.capacity_nominal == pytest.approx(68.0, abs=2.0)
    assert knee.capacity == pytest.approx(54.0, abs=2.0)
    assert knee.worst_margin == pytest.approx(1 - abs(knee.tau_required) / knee.capacity)
    # Over the whole hold the need is the same static one.
    s, hold = r.series, _hold(r, 2.0, 3.0)
    np.testing.assert_allclose(s.tau_required[hold, 0], knee.tau_required, atol=1e-6)


def test_k1_to_10_deg_is_unreachable_in_the_plant(k1_10_report):
    r = k1_10_report
    assert not r.reachable
    knee = r.joint("knee_flexion")
    assert not knee.reachable
    assert knee.q_deg == pytest.approx(10.0, abs=1.0)
    assert abs(knee.tau_required) == pytest.approx(38.0, abs=2.0)
    assert knee.capacity == pytest.approx(27.0, abs=2.0)
    assert knee.capacity_nominal == pytest.approx(34.0, abs=2.0)
    assert knee.worst_margin < 0 and knee.worst_margin_nominal < 0
    # The split of docs/problems.md: 11 N m of gravity plus 27 N m of passive moment.
    s, hold = r.series, _hold(r, 2.0, 3.0)
    gravity = -s.tau_dynamics[hold, 0]  # the shank's weight pulls toward flexion (+)
    passive = s.tau_passive[hold, 0]  # the stretched hamstrings pull toward flexion (+)
    np.testing.assert_allclose(gravity, 11.0, atol=1.0)
    np.testing.assert_allclose(passive, 27.0, atol=1.0)


def test_the_need_applied_as_a_torque_reproduces_the_reference_acceleration_k1(
    k1, k1_report
):
    """Oracle: the model's forward ODE with tau_req as disturbance torque, no activation."""
    model, s = k1.model, k1_report.series
    idx = np.random.default_rng(1).choice(s.t.size, 25, replace=False)
    for k in idx:
        x = model.state(s.q[k], s.qd[k], a=0.0)
        p = model.parameters(tau_dist=s.tau_required[k])
        xdot = np.array(model.ode(x, np.zeros(model.nu), p), dtype=float).ravel()
        np.testing.assert_allclose(xdot[model.nq:2 * model.nq], s.qdd[k], atol=1e-8)


def test_the_need_applied_as_a_torque_reproduces_the_reference_acceleration_l5(
    l5, l5_report
):
    """The same oracle on the full leg. The check's seat is a rigid support, the
    model's a spring at the exact reference pose, so the torque applied is the muscles'
    need plus the check's seat torque minus the model's."""
    model, s = l5.model, l5_report.series
    idx = np.random.default_rng(2).choice(s.t.size, 25, replace=False)
    for k in idx:
        x = model.state(s.q[k], s.qd[k], a=0.0)
        u = np.zeros(model.nu)
        seat_model = np.array(model.outputs(x, u, model.p_nominal)[3], dtype=float).ravel()
        tau = s.tau_required[k] + s.seat_support[k] - seat_model
        xdot = np.array(model.ode(x, u, model.parameters(tau_dist=tau)), dtype=float).ravel()
        np.testing.assert_allclose(xdot[model.nq:2 * model.nq], s.qdd[k], atol=1e-7)


@pytest.mark.parametrize("name", ["k1", "l5"])
def test_capacity_is_the_models_muscle_torque_at_full_activation(name, request):
    """Oracle: the model's tau_muscle with a = 1 on the groups pushing the need's way."""
    problem = request.getfixturevalue(name)
    report = request.getfixturevalue(f"{name}_report")
    model, s = problem.model, report.series
    for k in np.random.default_rng(3).choice(s.t.size, 10, replace=False):
        need = s.tau_required[k]
        direction = np.where(np.abs(need) > 1e-6, np.sign(need), 0.0)
        a = np.zeros(model.n_stim)
        for i, g in enumerate(model.stimulated):
            grp = muscle_group(g)
            j = model.free_joints.index(problem.model.limb.joint_names[grp.joint])
            a[i] = 1.0 if grp.sign == direction[j] else 0.0
        x = model.state(s.q[k], s.qd[k], a=a)
        for scale, cap in ((1.0, s.capacity_nominal[k]), (0.8, s.capacity[k])):
            out = model.outputs(x, np.zeros(model.nu), model.parameters(strength_scale=scale))
            tau_m = np.array(out[1], dtype=float).ravel()
            pushed = direction != 0
            np.testing.assert_allclose(tau_m[pushed], (direction * cap)[pushed], atol=1e-9)


# -------------------------------------------------------------------------------- L5


def test_l5_is_reachable_with_the_seat_as_a_support(l5_report):
    r = l5_report
    assert r.seat_rule == "support"
    assert r.reachable and r.reachable_nominal
    assert not r.thigh_into_seat and r.max_seat_penetration < 1e-3  # never into the seat
    assert r.joint("hip_flexion").worst_margin == pytest.approx(1.0)  # the seat carries it
    assert np.all(r.series.seat_force > 0)
    margins = {j.joint: j.worst_margin for j in r.joints}
    # docs/problems.md says every joint keeps >= 60 % in the plant. Measured: every joint
    # does; the tightest is hip rotation, 72 % (78 % at nominal strength), at the end of
    # the external rotation (with the paper's hip order it was 47 %, see below).
    for joint, m in margins.items():
        assert m >= 0.60, (joint, m)
    rot = r.joint("hip_rotation")
    assert rot.worst_margin == pytest.approx(0.719, abs=0.01)
    assert rot.worst_margin_nominal == pytest.approx(0.775, abs=0.01)
    assert rot.tau_required == pytest.approx(-4.1, abs=0.2)  # external rotators
    assert rot.capacity == pytest.approx(0.8 * 40 * 0.45, abs=1e-9)  # f_l = 1, at rest
    np.testing.assert_allclose(np.degrees(rot.pose), [90, 0, -15, 90, 0], atol=0.5)


def test_l5_abducted_hold_needs_no_hip_rotation_torque(l5_report):
    """In the abducted hold the seat pushes up against the stretched hamstrings' passive
    hip-extension moment (-22 N m). The hip rotation axis is the thigh's own long axis
    (ISB order), and the seat's push, the thigh's weight (both through that axis) and
    the weight of the shank and foot (in the vertical plane through it) have no moment
    about it, so the hold needs no rotation torque at all. (With the paper's order the
    rotation axis was fixed in the pelvis: the push had a lever of sin(20 deg) about it,
    7.6 N m, and hip rotation's margin fell to 47 %.)"""
    s, hold = l5_report.series, _hold(l5_report, 7.5, 8.5)
    hip, rot = 0, 2
    np.testing.assert_allclose(s.tau_required[hold, rot], 0.0, atol=1e-6)
    np.testing.assert_allclose(s.tau_passive[hold, hip], -22.1, atol=0.5)


def test_dorsiflexion_with_the_knee_near_straight_is_unreachable_at_the_ankle():
    r = check_reachability(problems.l5(moves_deg=DORSIFLEXION_KNEE_STRAIGHT))
    assert not r.reachable and not r.reachable_nominal
    ankle = r.joint("ankle_dorsiflexion")
    assert not ankle.reachable and ankle.worst_margin_nominal < 0
    assert ankle.q_deg == pytest.approx(15.0, abs=1.0)
    assert ankle.tau_required > 0  # dorsiflexion: the tibialis anterior
    assert ankle.tau_required > ankle.capacity_nominal > ankle.capacity
    # The need is the stretched calf's passive moment (at knee 10 deg: 22 N m).
    s, hold = r.series, _hold(r, 3.0, 4.0)
    np.testing.assert_allclose(-s.tau_passive[hold, 4], 22.5, atol=1.0)
    # The knee near straight is beyond the quadriceps too (the gastrocnemius, stretched
    # by the dorsiflexion, adds to the hamstrings' passive flexion moment).
    assert not r.joint("knee_flexion").reachable


def test_dorsiflexion_15_deg_at_the_l5_knee_angle_needs_about_15_n_m():
    """docs/problems.md's 'about 15 N m at 15 deg' is the passive calf at knee 30."""
    moves = (((90, 0, 0, 30, 15), 3.0, 1.0), ((90, 0, 0, 90, 0), 3.0, 0.0))
    ankle = check_reachability(problems.l5(moves_deg=moves)).joint("ankle_dorsiflexion")
    assert ankle.tau_required == pytest.approx(15.0, abs=1.0)
    assert ankle.worst_margin_nominal < 0 and ankle.worst_margin < 0


def test_rotation_with_abduction_keeps_the_thigh_on_the_seat():
    """With the ISB hip, abduction and rotation together leave the seated thigh level: the
    combined pose the paper's hip order drove 20 mm into the seat is reachable."""
    moves = (((90, 20, -10, 90, 0), 3.0, 1.0), ((90, 0, 0, 90, 0), 3.0, 0.0))
    r = check_reachability(problems.l5(moves_deg=moves))
    assert not r.thigh_into_seat and r.reachable
    assert r.max_seat_penetration < 1e-4
    assert "INTO THE SEAT" not in reachability_text(r)


def test_a_seat_obstacle_is_reported():
    """Lowering the thigh at the hip (hip flexion 85 deg with the knee 90) pushes it into
    the seat: the check says so and calls the exercise unreachable."""
    moves = (((80, 0, 0, 90, 0), 3.0, 1.0), ((90, 0, 0, 90, 0), 3.0, 0.0))
    r = check_reachability(problems.l5(moves_deg=moves))
    assert r.thigh_into_seat and not r.reachable
    assert r.max_seat_penetration > 5e-3
    assert "INTO THE SEAT" in reachability_text(r)


def test_thigh_lifted_off_the_seat_gets_no_support():
    """Lifted 10 deg off the seat, the hip flexors alone hold the thigh: they cannot."""
    moves = (((100, 0, 0, 90, 0), 3.0, 1.0), ((90, 0, 0, 90, 0), 3.0, 0.0))
    r = check_reachability(problems.l5(moves_deg=moves))
    hip = r.joint("hip_flexion")
    assert not hip.reachable and hip.q_deg == pytest.approx(100.0, abs=1.0)
    s, lifted = r.series, _hold(r, 3.0, 4.0)
    assert np.all(s.seat_force[lifted] == 0.0)
    assert np.all(s.seat_support[lifted] == 0.0)


# ------------------------------------------------------------------------ the options


def test_strength_scale_and_resolution(k1):
    r1 = check_reachability(k1, strength_scale=1.0, resolution=0.1)
    assert r1.series.t.size == 51 and r1.series.t[-1] == pytest.approx(5.0)
    np.testing.assert_allclose(r1.series.capacity, r1.series.capacity_nominal)
    r2 = check_reachability(k1, strength_scale=0.5, resolution=0.1)
    np.testing.assert_allclose(r2.series.capacity, 0.5 * r1.series.capacity_nominal)
    np.testing.assert_allclose(r2.series.tau_required, r1.series.tau_required)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"strength_scale": 0.0}, "strength_scale must be a finite number > 0"),
        ({"strength_scale": float("nan")}, "strength_scale"),
        ({"strength_scale": True}, "strength_scale"),
        ({"resolution": -0.1}, "resolution must be a finite number > 0"),
        ({"resolution": "0.02"}, "resolution"),
    ],
)
def test_bad_options_are_clear_errors(k1, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        check_reachability(k1, **kwargs)


def test_unknown_joint_is_a_clear_error(k1_report):
    with pytest.raises(ConfigError, match="hip_flexion"):
        k1_report.joint("hip_flexion")  # locked in K1


def test_series_are_read_only(k1_report):
    with pytest.raises(ValueError, match="read-only"):
        k1_report.series.tau_required[0, 0] = 1.0


def _quadriceps_only(tmp_path):
    f = tmp_path / "quads.toml"
    f.write_text(SUBJECT.format(name="quads") + '[electrodes]\ngroups = ["knee_extensors"]\n')
    return f


def test_a_need_without_capacity_is_unreachable(tmp_path):
    """No hamstring electrode: at the 90 deg start the knee needs 2.9 N m of flexion
    (the passive moment pushes it toward extension), and nothing can give it."""

    r = check_reachability(problems.k1(load_subject(_quadriceps_only(tmp_path))))
    knee = r.joint("knee_flexion")
    assert knee.groups == ("knee_extensors",)
    assert knee.worst_margin == -math.inf and not r.reachable
    assert knee.tau_required == pytest.approx(2.9, abs=0.3) and knee.capacity == 0.0
    d = r.to_dict()
    assert d["joints"][0]["worst_margin"] is None
    json.dumps(d, allow_nan=False)  # strict JSON: no Infinity
    assert "none stimulated" in reachability_text(r)


# ------------------------------------------------------------------------ text, plot


def test_text_has_a_row_per_joint_and_the_verdict(l5_report, k1_10_report):
    text = reachability_text(l5_report)
    for j in l5_report.joint_names:
        assert j in text
    assert "margin_%" in text and "capacity_Nm" in text and "verdict: reachable" in text
    assert "71.9" in text and "hip_external_rotators" in text
    bad = reachability_text(k1_10_report)
    assert "UNREACHABLE" in bad and "verdict: NOT reachable" in bad and "-37.8" in bad


def test_json_round_trip(tmp_path, k1_report):
    path = write_reachability_json(k1_report, tmp_path / "sub" / "r.json")
    d = json.loads(path.read_text())
    assert d["problem"] == "K1" and d["reachable"] is True
    assert d["joints"][0]["q_deg"] == pytest.approx(30.0, abs=0.1)
    assert len(d["series"]["t_s"]) == k1_report.series.t.size


@pytest.mark.slow
def test_plot_writes_a_png(tmp_path, k1_10_report, l5_report):
    pytest.importorskip("matplotlib")
    for r in (k1_10_report, l5_report):
        path = plot_reachability(r, tmp_path / f"{r.problem}.png")
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_plot_without_matplotlib_says_how_to_get_it(tmp_path, k1_report, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ModuleNotFoundError, match=r"emsmpc\[plots\]"):
        plot_reachability(k1_report, tmp_path / "x.png")


# --------------------------------------------------------------------------------- CLI


@pytest.mark.parametrize("name", ["K1", "l5"])
def test_cli_check_reachable_exits_0_and_writes_files(tmp_path, capsys, name):
    out = tmp_path / "out"
    assert main(["check", "--problem", name, "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "verdict: reachable" in stdout and "is reachable" in stdout
    d = json.loads((out / "reachability.json").read_text())
    assert d["problem"] == name.upper() and d["reachable"] is True
    if importlib.util.find_spec("matplotlib") is not None:
        assert (out / "reachability.png").stat().st_size > 10_000


def test_cli_check_unreachable_exits_1(tmp_path, capsys):
    weak = tmp_path / "weak.toml"
    # Quadriceps able-bodied maximum 60 instead of 210 N m: 16 N m at 30 deg in the plant.
    weak.write_text(SUBJECT.format(name="weak") + "[muscles.knee_extensors]\nT_max_Nm = 60.0\n")
    out = tmp_path / "out"
    assert main(["check", "--problem", "K1", "--subject", str(weak), "--out", str(out)]) == 1
    stdout = capsys.readouterr().out
    assert "NOT reachable" in stdout and "subject weak" in stdout
    assert json.loads((out / "reachability.json").read_text())["reachable"] is False


def test_cli_check_default_out_dir_is_per_problem(tmp_path, monkeypatch, capsys):
    """K1 and L5 checked one after the other keep both reports."""
    monkeypatch.chdir(tmp_path)
    assert main(["check", "--problem", "K1"]) == 0
    assert main(["check", "--problem", "l5"]) == 0
    k1 = json.loads((tmp_path / "emsmpc-out" / "check-K1" / "reachability.json").read_text())
    l5 = json.loads((tmp_path / "emsmpc-out" / "check-L5" / "reachability.json").read_text())
    assert (k1["problem"], l5["problem"]) == ("K1", "L5")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["check", "--problem", "K9"], "--problem must be one of ['K1', 'L5'], got 'K9'"),
        (["check", "--problem", "K1", "--subject", "missing.toml"], "missing.toml"),
    ],
)
def test_cli_check_bad_input_exits_2(argv, message, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err


def test_cli_check_out_not_a_directory_exits_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["check", "--problem", "K1", "--out", str(f)]) == 2
    assert "is not a writable directory" in capsys.readouterr().err


def test_cli_check_needs_a_problem(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["check"])
    assert exc.value.code == 2
    assert "--problem" in capsys.readouterr().err

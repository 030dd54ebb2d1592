"""``emsmpc ik`` on the shipped IMU example and on bad files; ``simulate --sensing imu``."""

from __future__ import annotations

import re

import numpy as np
import pytest
from helpers import HAVE_MPL, PNG_MAGIC, ROOT, run_cli, strict_json

from emsmpc.io.opensim import load_reference, read_storage
from emsmpc.io.orientation_files import read_orientations, write_orientations
from emsmpc.models import JOINT_NAMES

IMU = ROOT / "examples" / "imu"
TRUTH = ROOT / "examples" / "exercises" / "seated_leg.mot"


def test_ik_on_the_shipped_recording_recovers_the_exercise(tmp_path, capsys):
    """The example is the seated-leg exercise seen by four synthetic IMUs (2 deg noise,
    drift, unknown mountings): ik.mot loads as an exercise file and matches the
    exercise within 2 deg RMS on the sagittal joints and 3 deg on the others."""
    out = tmp_path / "ik"
    argv = ["ik", "--orientations", str(IMU / "seated_leg_orientations.sto"),
            "--calibration", str(IMU / "seated_static.sto"), "--out", str(out)]
    assert run_cli(argv) == 0
    stdout = capsys.readouterr().out
    assert "IMUs used: pelvis_imu, femur_r_imu, tibia_r_imu, calcn_r_imu" in stdout
    assert "time per frame: median" in stdout and f"{out / 'ik.mot'} written" in stdout
    table = read_storage(out / "ik.mot")
    assert table.in_degrees and "knee_angle_r" in table.labels and "pelvis_tilt" in table.labels
    got = load_reference(out / "ik.mot", JOINT_NAMES)
    truth = load_reference(TRUTH, JOINT_NAMES)
    t = read_orientations(IMU / "seated_leg_orientations.sto").time
    err = np.degrees(np.sqrt(np.mean((got(t)[0] - truth(t)[0]) ** 2, axis=0)))
    assert np.all(err[[2, 3, 4]] < 2.0), err
    assert np.all(err < 3.0), err
    assert (out / "summary.txt").read_text().strip() in stdout
    if HAVE_MPL:
        assert (out / "ik.png").read_bytes()[:8] == PNG_MAGIC


def test_ik_without_a_calibration_file_uses_the_first_row(tmp_path, capsys):
    """A recording that starts in the seated pose calibrates on its own first row."""
    static = read_orientations(IMU / "seated_static.sto")
    rec = read_orientations(IMU / "seated_leg_orientations.sto")
    both = write_orientations(tmp_path / "rec.sto", np.concatenate([[0.0], rec.time + 0.02]),
                              rec.labels, np.concatenate([static.quaternions[:1],
                                                          rec.quaternions]))
    assert run_cli(["ik", "--orientations", str(both), "--out", str(tmp_path / "o"),
                    "--quiet"]) == 0
    assert "calibration:" in capsys.readouterr().out
    got = load_reference(tmp_path / "o" / "ik.mot", JOINT_NAMES)
    assert np.degrees(np.abs(got(np.array([0.0]))[0] - np.radians([90, 0, 0, 90, 0]))).max() < 4


def _bad(tmp_path, text: str) -> str:
    path = tmp_path / "bad.sto"
    path.write_text(text)
    return str(path)


HEAD = "DataType=Quaternion\nversion=3\nendheader\ntime\tpelvis_imu\tfemur_r_imu\n"
ROW0 = "0\t1,0,0,0\t1,0,0,0\n"


@pytest.mark.parametrize(("text", "message"), [
    (HEAD + ROW0 + "0.01\t1,0,0,0\t0.5,0,0,0\n",
     r"line 6, column femur_r_imu: .*norm 0.5"),
    (HEAD + ROW0 + "0.01\tnan,0,0,0\t1,0,0,0\n", r"line 6, column pelvis_imu"),
    (HEAD + ROW0 + "0\t1,0,0,0\t1,0,0,0\n", r"strictly increasing.* line 6"),
    ("DataType=Quaternion\nversion=3\nendheader\ntime\tpelvis_imu\ttorso_imu\n" + ROW0,
     r"needs pelvis_imu and at least one of"),
])
def test_ik_bad_files_are_one_line_errors_naming_file_line_and_column(
        tmp_path, capsys, text, message):
    path = _bad(tmp_path, text)
    assert run_cli(["ik", "--orientations", path, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.sto" in err
    assert re.search(message, err), err


def test_ik_a_calibration_that_does_not_match_is_an_error(tmp_path, capsys):
    rec = IMU / "seated_leg_orientations.sto"
    cal = read_orientations(IMU / "seated_static.sto")
    short = write_orientations(tmp_path / "cal.sto", cal.time, cal.labels[:2],
                               cal.quaternions[:, :2])
    assert run_cli(["ik", "--orientations", str(rec), "--calibration", str(short),
                    "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "does not match the recording: it has no column tibia_r_imu, calcn_r_imu" in err


@pytest.mark.parametrize(("extra", "message"), [
    (["--pose-deg", "0,0,90"], "--pose-deg must be 5 comma-separated"),
    (["--pose-deg", "90,0,0,170,0"], "knee_flexion = 170.0 deg is outside its range"),
    (["--sensor-to-opensim-deg", "a,b,c"], "--sensor-to-opensim-deg must be 3"),
    (["--weights", "tibia_r_imu=-1"], "--weights must be LABEL=W pairs with W >= 0"),
    (["--weights", "hand_imu=0.5"], "weights name IMU columns ['hand_imu'] that are not used"),
    (["--pose", "lying"], "invalid choice: 'lying'"),
])
def test_ik_bad_options(tmp_path, capsys, extra, message):
    argv = ["ik", "--orientations", str(IMU / "seated_leg_orientations.sto"),
            "--out", str(tmp_path / "o"), *extra]
    assert run_cli(argv) == 2
    assert message in capsys.readouterr().err


def test_ik_pose_and_weights_reach_the_fit(tmp_path, capsys):
    """--pose standing on the seated example is told in the summary (and the angles move
    by the calibration pose's 90 deg); --weights change the fit (a lighter shank and foot
    leave the hip to the thigh IMU)."""
    rec = str(IMU / "seated_leg_orientations.sto")
    cal = str(IMU / "seated_static.sto")
    base = ["ik", "--orientations", rec, "--calibration", cal, "--quiet"]
    assert run_cli([*base, "--out", str(tmp_path / "a")]) == 0
    assert "calibration pose: seated" in (tmp_path / "a" / "summary.txt").read_text()
    assert "cannot tell seated from standing" in (tmp_path / "a" / "summary.txt").read_text()
    assert run_cli([*base, "--pose", "standing", "--out", str(tmp_path / "b")]) == 0
    summary = (tmp_path / "b" / "summary.txt").read_text()
    assert "calibration pose: standing" in summary and ", given" in summary
    assert run_cli([*base, "--weights", "tibia_r_imu=0.01,calcn_r_imu=0.01",
                    "--out", str(tmp_path / "c")]) == 0
    from emsmpc.io.opensim import read_storage

    a, b, c = (read_storage(tmp_path / d / "ik.mot") for d in "abc")
    # seated calibration: hip flexion about 90; standing calibration: about 0
    assert abs(np.median(a.column("hip_flexion_r")) - 90) < 6
    assert abs(np.median(b.column("hip_flexion_r"))) < 15
    shift = np.abs(a.column("hip_rotation_r") - c.column("hip_rotation_r")).max()
    assert 0.05 < shift < 10  # the weights matter, and only a little on this leg


def test_simulate_through_imus(tmp_path, capfd):
    out = tmp_path / "imu"
    assert run_cli(["simulate", "--sensing", "imu", "--noise", "imu", "--duration", "1",
                    "--quiet", "--out", str(out)]) == 0
    stdout = capfd.readouterr().out
    assert "measured through IMUs and IMU inverse kinematics" in stdout
    metrics = strict_json(out / "metrics.json")
    assert metrics["sensing"] == "imu" and metrics["verdict"] == "ok"
    assert metrics["rmse_deg"]["knee_flexion"] < 3.0

"""``emsmpc run`` (virtual clock, simulated plant, simulated stimulator) and ``emsmpc
replay`` of its log; the errors for an unavailable device and a malformed source."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import HAVE_MPL, PNG_MAGIC, run_cli

from emsmpc.io.closed_loop_files import read_trace_npz

UPDATE, STOP = 32, 34  # ScienceMode2 command ids (StartChannelListMode, StopChannelListMode)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    rc = run_cli(["run", "--problem", "K1", "--source", "sim", "--device", "sim",
                  "--virtual-clock", "--duration", "5", "--out", str(out), "--quiet"])
    return rc, out


def test_run_on_the_virtual_clock_writes_a_log_with_one_record_per_step(session, capsys):
    rc, out = session
    assert rc == 0
    lines = [json.loads(x) for x in (out / "session.jsonl").read_text().splitlines()]
    assert lines[0]["type"] == "header" and lines[0]["virtual_clock"] is True
    steps = [r for r in lines if r["type"] == "step"]
    run = [r for r in steps if r["phase"] == "run"]
    # 5 s of the exercise, then the planned end: the knee lowered to rest and released.
    assert len(run) == 250 and lines[-1] == {**lines[-1], "type": "end",
                                             "stop_reason": "completed", "end_path": "lowered"}
    assert len(steps) == 250 + lines[-1]["lower_steps"] + lines[-1]["ramp_steps"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["session"]["steps"] == 250 and metrics["session"]["misses"] == 0
    assert metrics["session"]["lower_steps"] == lines[-1]["lower_steps"] > 0
    assert metrics["rmse_deg"]["knee_flexion"] < 1.5  # measured 0.58 deg over 5 s
    arrays = read_trace_npz(out / "trace.npz")
    assert arrays["t_s"].shape == (len(steps),)
    np.testing.assert_allclose(arrays["t_s"], 0.02 * np.arange(len(steps)), atol=1e-12)


def test_replay_replots_the_log(session, tmp_path, capsys):
    _, out = session
    capsys.readouterr()
    assert run_cli(["replay", str(out / "session.jsonl"), "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "stop: completed" in text and "250 steps" in text
    a = read_trace_npz(tmp_path / "trace.npz")
    b = read_trace_npz(out / "trace.npz")
    np.testing.assert_array_equal(a["u"], b["u"])
    if HAVE_MPL:
        assert (tmp_path / "angles.png").read_bytes()[:8] == PNG_MAGIC


def test_the_session_is_written_as_an_opensim_motion_exact_to_the_log(session, tmp_path):
    """motion.mot: the measured angles under OpenSim's names (Rajagopal2015's knee sign),
    the locked hip and ankle at their angles; read back, the log's angles to 1e-12 rad."""
    from emsmpc.io.opensim import read_storage
    from emsmpc.io.session_log import read_session_log

    _, out = session
    log = read_session_log(out / "session.jsonl")
    assert log.header["version"] == 2 and log.header["hip_convention"] == "isb"
    table = read_storage(out / "motion.mot")
    assert table.in_degrees
    assert set(table.labels) == {"time", "hip_flexion_r", "hip_adduction_r", "hip_rotation_r",
                                 "knee_angle_r", "ankle_angle_r"}
    knee = np.radians(table.column("knee_angle_r"))
    np.testing.assert_allclose(knee, log.trace.q_meas[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(table.column("hip_flexion_r"), 90.0, atol=1e-12)
    for held in ("hip_adduction_r", "hip_rotation_r", "ankle_angle_r"):
        np.testing.assert_allclose(table.column(held), 0.0, atol=1e-12)
    # A log written before the ISB hip angles (version 1, no hip_convention) with hip
    # joints among its free joints cannot be written under OpenSim's names.
    lines = (out / "session.jsonl").read_text().splitlines()
    head = json.loads(lines[0])
    head.update(version=1, joint_names=["hip_rotation"], q_min=[-0.8], q_max=[0.7])
    head.pop("hip_convention")
    old = tmp_path / "old.jsonl"
    old.write_text("\n".join([json.dumps(head), *lines[1:]]) + "\n")
    from emsmpc.errors import ConfigError
    from emsmpc.io.session_log import write_session_motion

    with pytest.raises(ConfigError, match="predate the ISB / OpenSim convention"):
        write_session_motion(tmp_path / "m.mot", read_session_log(old))


@pytest.mark.slow
def test_run_can_replay_a_recording(session, tmp_path):
    _, out = session
    rc = run_cli(["run", "--source", "replay", str(out / "trace.npz"), "--virtual-clock",
                  "--duration", "10", "--out", str(tmp_path), "--quiet"])
    assert rc == 0  # the recording (the session with its end) runs out: a normal end
    n = read_trace_npz(out / "trace.npz")["t_s"].shape[0]
    end = json.loads((tmp_path / "session.jsonl").read_text().splitlines()[-1])
    assert end["stop_reason"] == "source_ended" and end["steps"] == n > 250
    assert end["end_path"] == "ramp"  # no lowering without a live sensor


def test_run_drives_a_rehastim2_on_its_pty_fake(tmp_path, capsys):
    """`emsmpc run --device rehastim2` end to end against the fake device: it
    initialises channel list mode, sends one update per step, stops at the end; without
    --port it says so."""
    pytest.importorskip("pysciencemode")
    from tests.devices.fake_rehastim2 import FakeRehaStim2

    with FakeRehaStim2() as fake:
        rc = run_cli(["run", "--device", "rehastim2", "--port", fake.path, "--virtual-clock",
                      "--duration", "1", "--out", str(tmp_path), "--quiet"])
        assert rc == 0, capsys.readouterr().err
        updates = fake.count(UPDATE)  # ScienceMode2 StartChannelListMode: one per step
        last = fake.commands()[-1]
    assert updates >= 49 and last == STOP
    assert run_cli(["run", "--device", "rehastim2", "--virtual-clock", "--duration", "1",
                    "--out", str(tmp_path / "x")]) == 2
    assert "--device rehastim2 needs --port" in capsys.readouterr().err


@pytest.mark.parametrize("source", [["udp"], ["replay"], ["sim", "x"], ["tcp", "9"]])
def test_run_names_a_malformed_source(tmp_path, capsys, source):
    rc = run_cli(["run", "--source", *source, "--virtual-clock", "--duration", "1",
                  "--out", str(tmp_path)])
    assert rc == 2 and "--source must be" in capsys.readouterr().err


def test_run_start_up_check_refuses_duplicate_channels(tmp_path, capsys):
    subject = tmp_path / "s.toml"
    subject.write_text('[subject]\nbody_mass_kg = 75.0\nheight_m = 1.75\nsex = "male"\n'
                       '[electrodes]\ngroups = ["knee_extensors", "knee_flexors"]\n')
    rc = run_cli(["run", "--subject", str(subject), "--channels", "1,1", "--virtual-clock",
                  "--duration", "1", "--out", str(tmp_path), "--quiet"])
    assert rc == 1 and "start-up check failed" in capsys.readouterr().err


@pytest.mark.slow
def test_run_replays_an_imu_orientation_file(tmp_path, capsys):
    from pathlib import Path

    imu = Path(__file__).resolve().parents[2] / "examples" / "imu"
    rc = run_cli(["run", "--source", "replay", str(imu / "seated_leg_orientations.sto"),
                  "--calibration", str(imu / "seated_static.sto"), "--virtual-clock",
                  "--duration", "20", "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    assert "IMU inverse kinematics of 700 frames" in capsys.readouterr().out
    lines = [json.loads(x) for x in (tmp_path / "session.jsonl").read_text().splitlines()]
    assert lines[-1]["stop_reason"] == "source_ended" and lines[-1]["steps"] == 700
    knee = np.degrees([r["q"][0] for r in lines if r["type"] == "step"])
    # The example's knee: seated at about 90 deg, extended to about 40 deg and back.
    assert 80 < knee[0] < 100 and knee.min() < 45

"""``emsmpc run --source sim`` and ``emsmpc simulate`` build the plant's delay and the
controller's compensation from one description (issue 30, finding 3)."""

from __future__ import annotations

import json

import pytest
from helpers import run_cli


@pytest.mark.parametrize("noise, delay_s", [("imu", 0.025), ("nominal", 0.0)])
def test_run_and_simulate_compensate_the_delay_of_the_same_plant(tmp_path, noise, delay_s):
    run_out, sim_out = tmp_path / "run", tmp_path / "sim"
    assert run_cli(["run", "--problem", "K1", "--source", "sim", "--device", "sim",
                    "--noise", noise, "--virtual-clock", "--duration", "0.2",
                    "--out", str(run_out), "--quiet"]) == 0
    assert run_cli(["simulate", "--problem", "K1", "--noise", noise, "--duration", "0.2",
                    "--out", str(sim_out), "--quiet"]) == 0
    header = json.loads((run_out / "session.jsonl").read_text().splitlines()[0])
    metrics = json.loads((sim_out / "metrics.json").read_text())
    # The session's plant has the noise case's delay, and the controller compensates it.
    assert header["plant_delay_s"] == pytest.approx(delay_s, abs=1e-12)
    assert header["controller_info"]["delay_s"] == pytest.approx(delay_s, abs=1e-12)
    # simulate: the same plant delay, the same compensation.
    assert metrics["plant_delay_s"] == pytest.approx(delay_s, abs=1e-12)
    assert metrics["controller_info"]["delay_s"] == pytest.approx(
        header["controller_info"]["delay_s"], abs=1e-12)

"""The session log survives kill -9: a runner in real time in a subprocess, killed after
about 2 s; the log parses (a partial last line dropped) and its last record is from
less than a second before the kill."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from emsmpc.io.session_log import read_session_log

CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from emsmpc.controllers.base import Status
    from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
    from emsmpc.ocp.problems import k1
    from emsmpc.devices import SimulatedStimulator
    from emsmpc.runtime import (MonotonicClock, ReplaySource, Runner,
                                RunnerSettings)

    p = k1()
    m = p.model

    class Constant:
        name = "constant"
        def __init__(self):
            self.safety = SafetyLayer.for_problem(p)
            self.u = np.zeros(self.safety.nu)
        def reset(self, x0):
            pass
        def step(self, t, meas):
            self.u, _ = self.safety.limit(np.full(self.safety.nu, 0.3), self.u)
            return self.safety.command(self.u, Status.OK)

    t = np.arange(6000) * p.dt
    q = np.full((6000, 1), p.x0[0])
    Runner(p, Constant(), SimulatedStimulator(m.device), ReplaySource(t, q, 0 * q),
           MonotonicClock(), sys.argv[1], RunnerSettings(duration_s=100.0)).run()
""")


@pytest.mark.slow
def test_log_survives_kill_minus_9(tmp_path, cores):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    log = tmp_path / "session.jsonl"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    child = subprocess.Popen([sys.executable, str(script), str(log)], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        give_up = time.monotonic() + 120.0
        while not (log.exists() and log.read_text().count("\n") >= 3):
            assert child.poll() is None, child.stderr.read().decode()
            assert time.monotonic() < give_up, "the child never started its session"
            time.sleep(0.05)
        time.sleep(2.0)
        kill_wall = time.time()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    session = read_session_log(log)
    assert session.end is None and session.dropped_lines <= 1
    ks = [r["k"] for r in session.records]
    assert ks == list(range(len(ks))) and len(ks) >= 2
    loss_s = kill_wall - session.records[-1]["wall"]
    assert loss_s < 1.0, f"the last record is {loss_s:.3f} s older than the kill"
    print(f"kill -9: {len(ks)} records kept, the last {1e3 * loss_s:.1f} ms before the kill")

"""The guardian process: what it costs per send, and how fast it stops a dead runner.

- ``round_trip``: one request through the guardian and back (heartbeat, and a send to a
  guardian that owns the simulated stimulator or the RehaStim2 on its pty fake), against
  the same send without a guardian; back to back, and at 50 Hz for the RehaStim2.
- ``kill``: a runner-like child process sends at 50 Hz through a guardian that owns the
  RehaStim2 on the fake, and is killed with SIGKILL; from the kill to the guardian's end
  of file (its log) and to the fake's receipt of StopChannelListMode.
- ``hang``: the same child is stopped with SIGSTOP; from the last update the fake got to
  the guardian's Stop (heartbeat_timeout_s 0.1 s).
- ``start_s``: from ``open()`` to a guardian that answers (it imports emsmpc).

The pty fake is the test suite's (``tests/devices/fake_rehastim2.py``): run from a source
checkout. Writes ``benchmarks/results/guardian.json`` and ``guardian.md``; ``--quick``
(fewer samples and runs) writes ``guardian_quick.*``.

    python benchmarks/guardian.py [--quick]
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from emsmpc.controllers.base import Command  # noqa: E402
from emsmpc.devices import (  # noqa: E402
    GuardedStimulator,
    GuardianSpec,
    RehaStim2,
    SimulatedStimulator,
    StimulatorConfig,
)
from tests.devices.fake_rehastim2 import FakeRehaStim2  # noqa: E402

CONFIG = StimulatorConfig(("knee_extensors", "knee_flexors"), (1, 3), 50.0)
START, STOP = 32, 34
U = Command(u=np.array([0.3, 0.3]))

CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from emsmpc.controllers.base import Command
    from emsmpc.devices import GuardedStimulator, GuardianSpec, StimulatorConfig

    port, log, ballast_mb = sys.argv[1], sys.argv[2], int(sys.argv[3])
    ballast = bytearray(ballast_mb << 20)  # memory the kernel must free before the pipe closes
    spec = GuardianSpec(backend="rehastim2", port=port, init_timeout_s=1.0,
                        stall_timeout_s=None, heartbeat_timeout_s=0.1)
    stim = GuardedStimulator(spec, log_path=log)
    stim.open()
    stim.configure(StimulatorConfig(("knee_extensors", "knee_flexors"), (1, 3), 50.0))
    t0 = time.perf_counter()
    k = 0
    while True:
        time.sleep(max(0.0, t0 + 0.02 * k - time.perf_counter()))
        stim.send(Command(u=np.array([0.3, 0.3])), 0.02 * k)
        k += 1
""")


def _sends(stim, n: int, period_s: float = 0.0) -> list[float]:
    """s per send() call, n of them (after 20 warm-up sends), every period_s."""
    out = []
    for k in range(n + 20):
        t0 = time.perf_counter()
        stim.send(U, 0.02 * k)
        if k >= 20:
            out.append(time.perf_counter() - t0)
        if period_s:
            time.sleep(max(0.0, period_s - (time.perf_counter() - t0)))
    return out


def round_trip(quick: bool, tmp: Path) -> dict:
    n, n_paced = (200, 50) if quick else (3000, 500)
    res: dict = {"n": n, "n_paced": n_paced}
    direct = SimulatedStimulator()
    with direct:
        direct.configure(CONFIG)
        res["simulated_direct_ms"] = quantiles_ms(_sends(direct, n))
    t0 = time.perf_counter()
    guarded = GuardedStimulator(GuardianSpec(heartbeat_timeout_s=30.0),
                                log_path=tmp / "rt.jsonl")
    with guarded:
        res["start_s"] = time.perf_counter() - t0
        guarded.configure(CONFIG)
        beats = []
        for _ in range(n):
            a = time.perf_counter()
            guarded.heartbeat()
            beats.append(time.perf_counter() - a)
        res["heartbeat_ms"] = quantiles_ms(beats)
        res["simulated_guarded_ms"] = quantiles_ms(_sends(guarded, n))
    with FakeRehaStim2() as fake:
        with RehaStim2(fake.path, stall_timeout_s=None) as stim:
            stim.configure(CONFIG)
            res["rehastim2_direct_ms"] = quantiles_ms(_sends(stim, n))
            res["rehastim2_direct_50hz_ms"] = quantiles_ms(_sends(stim, n_paced, 0.02))
    with FakeRehaStim2() as fake:
        spec = GuardianSpec(backend="rehastim2", port=fake.path, heartbeat_timeout_s=30.0)
        with GuardedStimulator(spec, log_path=tmp / "rt2.jsonl") as stim:
            stim.configure(CONFIG)
            res["rehastim2_guarded_ms"] = quantiles_ms(_sends(stim, n))
            res["rehastim2_guarded_50hz_ms"] = quantiles_ms(_sends(stim, n_paced, 0.02))
    return res


def _child(tmp: Path, port: str, log: Path, ballast_mb: int = 0) -> subprocess.Popen:
    script = tmp / "child.py"
    script.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, str(script), port, str(log), str(ballast_mb)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _events(log: Path) -> list[dict]:
    return [json.loads(x) for x in log.read_text().splitlines() if x.strip()]


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def _first_stop_after(fake: FakeRehaStim2, t: float):
    return next((f for f in list(fake.frames) if f.command == STOP and f.t > t), None)


def kill_runs(quick: bool, tmp: Path, how: str, ballast_mb: int = 0) -> dict:
    """SIGKILL (how "kill") or SIGSTOP ("hang") of the child, ``runs`` times; with
    ``ballast_mb`` of memory held by the child."""
    runs = 1 if quick else (5 if ballast_mb else 10)
    out = []
    for r in range(runs):
        log = tmp / f"{how}{ballast_mb}_{r}.jsonl"
        with FakeRehaStim2() as fake:
            child = _child(tmp, fake.path, log, ballast_mb)
            try:
                if not fake.wait_count(START, 25, timeout_s=120.0):
                    raise RuntimeError("the child runner never started")
                t_sig, mono_sig = time.perf_counter(), time.monotonic()
                os.kill(child.pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
                if not _wait(lambda t=t_sig: _first_stop_after(fake, t) is not None, 5.0):
                    raise RuntimeError("no Stop reached the fake")
                stop = _first_stop_after(fake, t_sig)
                if how == "kill":
                    _wait(lambda log=log: _events(log)[-1]["event"] == "exit", 5.0)
                    ev = _events(log)
                    gone = next(e for e in ev if e["event"] == "runner_gone")
                    first = next(e for e in ev if e["event"] in ("runner_gone",
                                                                 "heartbeat_missed"))
                    out.append({"kill_to_stop_s": stop.t - t_sig,
                                "kill_to_eof_s": gone["mono_s"] - mono_sig,
                                "by_heartbeat": first["event"] == "heartbeat_missed"})
                else:
                    last = max(f.t for f in fake.frames if f.command == START and f.t < stop.t)
                    missed = next(e for e in _events(log) if e["event"] == "heartbeat_missed")
                    out.append({"last_update_to_stop_s": stop.t - last,
                                "silence_s": missed["silence_s"]})
            finally:
                if how == "hang":
                    os.kill(child.pid, signal.SIGCONT)
                child.kill()
                child.wait()
    keys = [k for k in out[0] if k != "by_heartbeat"]
    res = {"runs": runs, "ballast_mb": ballast_mb,
           **{k: quantiles_ms([o[k] for o in out]) for k in keys},
           "samples_ms": [{k: 1e3 * o[k] for k in keys} for o in out]}
    if how == "kill":
        res["stopped_by_heartbeat"] = sum(o["by_heartbeat"] for o in out)
    return res


def _row(name: str, q: dict) -> str:
    return (f"| {name} | {q['median']:.3f} | {q['p90']:.3f} | {q['p99']:.3f} | {q['max']:.3f} "
            f"| {q['n']} |")


def markdown(res: dict, path: Path) -> None:
    rt = res["round_trip"]
    out = ["# The guardian process", "", f"{res['machine']['platform']}", "",
           f"Starting a guardian (open() to its first answer): {rt['start_s']:.2f} s.", "",
           "## Round trip per call (ms)", "",
           "| call | median | p90 | p99 | max | n |", "|---|---|---|---|---|---|",
           _row("SimulatedStimulator.send, no guardian", rt["simulated_direct_ms"]),
           _row("GuardedStimulator.heartbeat (simulated)", rt["heartbeat_ms"]),
           _row("GuardedStimulator.send (simulated)", rt["simulated_guarded_ms"]),
           _row("RehaStim2.send on the fake, no guardian", rt["rehastim2_direct_ms"]),
           _row("the same at 50 Hz", rt["rehastim2_direct_50hz_ms"]),
           _row("GuardedStimulator.send (RehaStim2 on the fake)", rt["rehastim2_guarded_ms"]),
           _row("the same at 50 Hz", rt["rehastim2_guarded_50hz_ms"]), "",
           "Back to back, then one send every 20 ms (at 50 Hz each process sleeps between "
           "sends and is woken again: the wake-ups cost more than the pipe).", ""]
    k, h, b = res["kill"], res["hang"], res["kill_ballast"]
    mb = b["ballast_mb"]
    out += ["## A runner that dies or hangs (RehaStim2 on the fake, ms)", "",
            "| event | median | p90 | p99 | max | runs |", "|---|---|---|---|---|---|",
            _row("SIGKILL -> the guardian's end of file", k["kill_to_eof_s"]),
            _row("SIGKILL -> StopChannelListMode at the device", k["kill_to_stop_s"]),
            _row(f"SIGKILL of a runner holding {mb} MB -> end of file", b["kill_to_eof_s"]),
            _row(f"SIGKILL of a runner holding {mb} MB -> Stop", b["kill_to_stop_s"]),
            _row("SIGSTOP: last update -> Stop (heartbeat 100 ms)", h["last_update_to_stop_s"]),
            "", "The kernel frees a killed process's memory before it closes its files, so "
            "the end of file comes later the more memory the runner held; while "
            "stimulating, the heartbeat (100 ms after the last request) bounds the Stop "
            f"anyway: it came first in {b['stopped_by_heartbeat']} of {b['runs']} runs with "
            f"{mb} MB and in {k['stopped_by_heartbeat']} of {k['runs']} without.", ""]
    path.write_text("\n".join(out))


def main() -> int:
    args = script_parser(__doc__).parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res = {"machine": machine_info(), "quick": args.quick,
               "round_trip": round_trip(args.quick, tmp),
               "kill": kill_runs(args.quick, tmp, "kill"),
               "kill_ballast": kill_runs(args.quick, tmp, "kill", ballast_mb=1024),
               "hang": kill_runs(args.quick, tmp, "hang")}
    write_results(res, args.out, "guardian", args.quick, markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())

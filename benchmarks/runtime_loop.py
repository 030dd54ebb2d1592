"""The real-time runner: jitter in real time, and a soak on the virtual clock.

- ``jitter``: 10 s sessions on the monotonic clock with the simulated stimulator:
  K1 with the simulated plant in the loop (hardware-in-the-loop without hardware), and
  K1 and L5 replaying a recorded closed loop (the plant's integration out of the loop,
  as with a real leg). Per session: send time minus deadline (the jitter) and the
  measurement-to-command latency, median / p99 / max; misses; the stop reason.
- ``soak``: one hour of K1 on the virtual clock with the simulated plant: steps, misses,
  commands outside the device profile at the stimulator (must be 0), and the process's
  resident memory (sampled every simulated minute: its growth after the first minute).

Writes ``benchmarks/results/runtime_loop.json`` and ``runtime_loop.md``; ``--quick``
(2 s sessions, a 60 s soak) writes ``runtime_loop_quick.*``.

    python benchmarks/runtime_loop.py [--quick] [--only jitter|soak]
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.controllers.rti import RtiController
from emsmpc.devices import SimulatedStimulator
from emsmpc.io.session_log import read_session_log
from emsmpc.ocp import problems
from emsmpc.runtime import (
    MonotonicClock,
    ReplaySource,
    Runner,
    RunnerSettings,
    SimulatedPlantSource,
    VirtualClock,
)
from emsmpc.sim import ClosedLoopSettings, closed_loop


def _out_of_profile_units(current_ma, pulse_width_us, device) -> int:
    """1 when a send's device units leave the profile (current, width, charge), else 0."""
    cur, pw = np.asarray(current_ma, float), np.asarray(pulse_width_us, float)
    top = device.max_current_ma * device.max_pulse_width_us * 1e-3
    return int(np.any((cur > device.max_current_ma) | (pw > device.max_pulse_width_us)
                      | (cur * pw * 1e-3 > top + 1e-9) | (cur < 0) | (pw < 0)))


def _out_of_profile(stim: SimulatedStimulator, device) -> int:
    """Sends the stimulator recorded outside the profile's current, width and charge."""
    return sum(_out_of_profile_units(r.current_ma, r.pulse_width_us, device)
               for r in stim.records)


def _rss_mb() -> float:
    """The process's resident memory now, MB (Linux /proc; NaN elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return float("nan")
    return pages * resource.getpagesize() / 1e6


def _session(problem, source, clock, duration: float, log: Path) -> dict:
    # L5 stimulates ten groups: more than one 8-channel RehaStim2 has (two devices, or a
    # 10-channel simulated one as here).
    stim = SimulatedStimulator(problem.model.device, max_channels=max(8, problem.model.nu))
    t0 = time.perf_counter()
    res = Runner(problem, RtiController(problem), stim, source, clock, log,
                 RunnerSettings(duration_s=duration)).run()
    wall = time.perf_counter() - t0
    records = read_session_log(log).records
    latency = [r["latency_s"] for r in records if r.get("latency_s") is not None]
    return {"stop_reason": res.stop_reason.value, "steps": res.steps, "misses": res.misses,
            "max_run_of_misses": res.max_run_of_misses,
            "jitter_ms": quantiles_ms(res.send_offset_s),
            "latency_ms": quantiles_ms(np.array(latency, float)),
            "out_of_profile": _out_of_profile(stim, problem.model.device),
            "wall_s": wall}


def _replay_source(problem, duration: float) -> ReplaySource:
    """The measurements of an offline-clock closed loop of the same problem."""
    tr = closed_loop(problem, RtiController(problem), ClosedLoopSettings(duration=duration))
    return ReplaySource(tr.t_s, tr.q_meas, tr.qd_meas)


def jitter(quick: bool, tmp: Path) -> list[dict]:
    T = 2.0 if quick else 10.0
    rows = []
    k1, l5 = problems.k1(), problems.l5()
    cases = [("K1", "simulated plant", k1, lambda: SimulatedPlantSource(k1)),
             ("K1", "replay", k1, lambda: _replay_source(k1, T + 1.0)),
             ("L5", "replay", l5, lambda: _replay_source(l5, T + 1.0))]
    for name, kind, problem, make in cases:
        source = make()
        r = _session(problem, source, MonotonicClock(), T, tmp / f"{name}-{kind}.jsonl")
        rows.append({"problem": name, "source": kind, "duration_s": T, **r})
        print(f"jitter {name} {kind}: median {r['jitter_ms']['median']:.2f} ms, p99 "
              f"{r['jitter_ms']['p99']:.2f} ms, misses {r['misses']}, {r['stop_reason']}",
              flush=True)
    return rows


def soak(quick: bool, tmp: Path) -> dict:
    T = 60.0 if quick else 3600.0
    k1 = problems.k1()
    # A bounded history: the stimulator's record of every send would otherwise be the
    # memory growth measured; every send is checked against the profile as it is made.
    stim = SimulatedStimulator(k1.model.device, history=100)
    bad = [0]
    send = stim.send

    def checked_send(command, t):
        result = send(command, t)
        bad[0] += _out_of_profile_units(result.current_ma, result.pulse_width_us,
                                        k1.model.device)
        return result

    stim.send = checked_send
    source = SimulatedPlantSource(k1)
    heap: list[tuple[float, float]] = []

    def progress(*_args) -> None:  # the runner's progress hook: sample the memory
        now = clock.now() - clock_t0
        if not heap or now - heap[-1][0] >= 60.0:
            heap.append((now, _rss_mb()))

    clock = VirtualClock()
    clock_t0 = clock.now()
    t0 = time.perf_counter()
    res = Runner(k1, RtiController(k1), stim, source, clock, tmp / "soak.jsonl",
                 RunnerSettings(duration_s=T), progress=progress).run()
    wall = time.perf_counter() - t0
    h = np.array(heap) if heap else np.zeros((0, 2))
    growth = float(h[-1, 1] - h[min(1, len(h) - 1), 1]) if len(h) > 1 else 0.0
    return {"session_s": T, "stop_reason": res.stop_reason.value, "steps": res.steps,
            "misses": res.misses, "out_of_profile": bad[0], "sends": stim.sends,
            "wall_s": wall, "rss_mb": h.tolist(),
            "rss_growth_mb_after_first_minute": growth,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "log_mb": (tmp / "soak.jsonl").stat().st_size / 1e6}


def markdown(res: dict, path: Path) -> None:
    out = ["# The real-time runner", "", f"{res['machine']['platform']}", ""]
    if res.get("jitter"):
        out += ["## Jitter (real time, monotonic clock, simulated stimulator)", "",
                "| problem | source | steps | misses | jitter median / p99 / max (ms) | "
                "latency median / p99 / max (ms) | stop |", "|---|---|---|---|---|---|---|"]
        for r in res["jitter"]:
            j, lat = r["jitter_ms"], r["latency_ms"]
            out.append(f"| {r['problem']} | {r['source']} | {r['steps']} | {r['misses']} | "
                       f"{j['median']:.2f} / {j['p99']:.2f} / {j['max']:.2f} | "
                       f"{lat['median']:.2f} / {lat['p99']:.2f} / {lat['max']:.2f} | "
                       f"{r['stop_reason']} |")
        out.append("")
    s = res.get("soak")
    if s:
        out += ["## Soak (virtual clock, K1, simulated plant and stimulator)", "",
                f"- session: {s['session_s']:.0f} s, {s['steps']} steps ({s['sends']} sends), stop "
                f"{s['stop_reason']}, {s['misses']} misses",
                f"- commands outside the device profile at the stimulator: "
                f"{s['out_of_profile']}",
                f"- resident memory growth after the first minute: "
                f"{s['rss_growth_mb_after_first_minute']:.2f} MB; peak RSS "
                f"{s['peak_rss_mb']:.0f} MB; log {s['log_mb']:.1f} MB",
                f"- wall time: {s['wall_s']:.0f} s", ""]
    path.write_text("\n".join(out))


def main() -> int:
    parser = script_parser(__doc__)
    parser.add_argument("--only", choices=["jitter", "soak"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res = {"machine": machine_info(), "quick": args.quick,
               "jitter": None if args.only == "soak" else jitter(args.quick, tmp),
               "soak": None if args.only == "jitter" else soak(args.quick, tmp)}
    write_results(res, args.out, "runtime_loop", args.quick, markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())

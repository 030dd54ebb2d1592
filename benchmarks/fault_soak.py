"""An hour of sessions with every fault class in turn: does every way a session ends stay
safe, and does the process stay flat?

K1 with the RTI controller on the simulated plant (20 % weaker muscles, the session's
sensor noise) and the simulated stimulator, on the virtual clock; one controller for the
whole hour (reset at every start, as a runner restarted by the operator would be). The
sessions cycle through the fault classes, each injected once at a random time of a 60 s
session (seeded):

- ``none``: the planned end (the leg lowered to rest, then released);
- ``sensor_gap``: 60 ms without a fresh reading (under the 100 ms age limit: the
  session goes on);
- ``sensor_loss``: 300 ms without one (the session stops: stale_sensor, open-loop ramp);
- ``nan``: 0.3 s of NaN readings (fresh but invalid: the controller ramps down, its
  estimate stays bounded, the re-entry is named; the session goes on);
- ``outlier``: one reading 2 rad off (rejected or filtered; the session goes on);
- ``device_timeout``: the stimulator does not acknowledge one update (the backend stops
  it; the session stops: device_error, cut);
- ``controller_exception``: the controller raises once (controller_error, open-loop ramp);
- ``runner_restart``: the runner dies (SIGKILL) in real time in a child process that
  drives a stimulator through the guardian (``GuardedStimulator``, simulated backend);
  the guardian's log says when Stop went out after the death. Then the next session
  starts (a deliberate restart: open and configure again).

Per session it checks every command the stimulator received against the device
profile and the safety limits (current, pulse width, charge, u in [0, u_cap], the rate
limit between consecutive sends), counts updates that reached the device after a Stop
(a ``_send`` after ``_stop`` without a ``_configure`` between), counts exceptions that
escaped ``Runner.run``, checks the session log (one record per step, contiguous, an end
record, the last run record within one sample of the fault for the faults that stop),
the controller's state estimate (inside the range of motion + 5 deg, |qd| within the
estimator's speed bound) and samples the memory after every session: resident, and
resident after glibc's ``malloc_trim`` (what is in use: the harness's file reading and
child processes fragment the heap, which raw RSS counts as growth). The run fails if
the memory in use grows by 10 MB or more after the first cycle.

Writes ``benchmarks/results/fault_soak.json``, ``fault_soak.md`` and ``fault_soak.png``;
``--quick`` (one session of each class, 3 s each) ``fault_soak_quick.*``.

    python benchmarks/fault_soak.py [--quick] [--minutes 60]
"""

from __future__ import annotations

import ctypes
import gc
import json
import math
import os
import resource
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter
from pathlib import Path

import numpy as np
from _common import machine_info, script_parser, write_results

from emsmpc.controllers.base import Measurement
from emsmpc.controllers.estimation import speed_bounds
from emsmpc.controllers.rti import RtiController
from emsmpc.controllers.safety import device_units
from emsmpc.devices import SimulatedStimulator
from emsmpc.ocp import problems
from emsmpc.runtime import Runner, RunnerSettings, SimulatedPlantSource, VirtualClock

FAULTS = ("none", "sensor_gap", "sensor_loss", "nan", "outlier", "device_timeout",
          "controller_exception", "runner_restart")
#: The faults after which the session must stop, and how.
STOPPING = {"sensor_loss": ("stale_sensor", "ramp"), "device_timeout": ("device_error", "cut"),
            "controller_exception": ("controller_error", "ramp")}


def _rss_mb() -> float:
    """The process's resident memory now, MB (Linux /proc)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * resource.getpagesize() / 1e6


def _rss_sample() -> tuple[float, float]:
    """(resident MB after a garbage collection, the same after glibc's malloc_trim).

    The first is what the process holds; the second what it still uses: malloc keeps
    freed heap it cannot return while the heap is fragmented (the harness reads logs
    and starts child processes between sessions; measured: 1 MB more resident per
    child started, and none after malloc_trim). NaN where glibc is not there."""
    gc.collect()
    raw = _rss_mb()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        return raw, math.nan
    return raw, _rss_mb()


class CheckedStimulator(SimulatedStimulator):
    """The simulated stimulator, checking at the device (the ``_send`` hook: what would
    go on the wire) every update against the limits and the Stop rule."""

    def __init__(self, problem, safety, **kw) -> None:
        super().__init__(problem.model.device, max_channels=max(8, problem.model.nu),
                         sleep=False, history=10, **kw)
        self.device, self.safety = problem.model.device, safety
        self.out_of_bounds = 0
        self.after_stop = 0
        self.checked = 0
        self._seen_stop = False
        self._prev: np.ndarray | None = None

    def _configure(self, config) -> None:
        super()._configure(config)
        self._seen_stop, self._prev = False, None

    def _stop(self) -> None:
        self._seen_stop = True
        super()._stop()

    def _send(self, current_ma, pulse_width_us, t):
        self.checked += 1
        if self._seen_stop:
            self.after_stop += 1
        d, s = self.device, self.safety
        cur, pw = np.asarray(current_ma, float), np.asarray(pulse_width_us, float)
        charge = cur * pw * 1e-3
        bad = bool(np.any((cur < 0) | (cur > s.max_current_ma + 1e-9) | (pw < 0)
                          | (pw > s.max_pulse_width_us + 1e-9)
                          | (charge > s.max_charge_uc + 1e-9)))
        # The intensity that gave these units (current mode: u maps to current).
        u = np.interp(cur, *_current_curve(d)) if d.mode == "current" else None
        if u is not None:
            bad |= bool(np.any(u > s.u_cap + 1e-6))
            if self._prev is not None:
                bad |= bool(np.any(u - self._prev > s.limits.du_max + 1e-6))
            self._prev = u
        self.out_of_bounds += bad
        return super()._send(current_ma, pulse_width_us, t)


_CURVES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _current_curve(device) -> tuple[np.ndarray, np.ndarray]:
    """(current mA, u) on a fine grid: device_units inverted by interpolation."""
    key = id(device)
    if key not in _CURVES:
        u = np.linspace(0.0, 1.0, 20001)
        _CURVES[key] = (device_units(u, device)[0], u)
    return _CURVES[key]


class FaultySource:
    """A source with one fault at ``t_fault`` s (module docstring)."""

    def __init__(self, inner: SimulatedPlantSource, fault: str, t_fault: float,
                 dt: float) -> None:
        self.inner, self.fault, self.t_fault, self.dt = inner, fault, t_fault, dt
        self.name = f"sim+{fault}"
        self.finished = False
        self.fresh = False
        self._last_good_t = -math.inf

    def _window(self, t: float, length: float) -> bool:
        return self.t_fault <= t < self.t_fault + length - 1e-9

    def read(self, t: float):
        m = self.inner.read(t)
        if self.fault in ("sensor_gap", "sensor_loss") and self._window(
                t, 0.06 if self.fault == "sensor_gap" else 0.3):
            self.fresh = False
            return m if self._last_good_t > -math.inf else None
        self.fresh = self.inner.fresh
        if m is None:
            return None
        if self.fresh:
            self._last_good_t = t
        if self.fault == "nan" and self._window(t, 0.3):
            return Measurement(m.t, np.full_like(m.q, np.nan), np.full_like(m.qd, np.nan))
        if self.fault == "outlier" and self._window(t, self.dt):
            return Measurement(m.t, m.q + 2.0, m.qd)
        return m

    def age(self, t: float) -> float:
        return t - self._last_good_t

    def apply(self, u, t: float) -> None:
        self.inner.apply(u, t)

    def truth(self):
        return self.inner.truth()

    def close(self) -> None:
        self.inner.close()


class FaultyController:
    """The RTI controller, raising once at ``t_fault`` for ``controller_exception``."""

    def __init__(self, ctrl: RtiController) -> None:
        self.ctrl = ctrl
        self.name = ctrl.name
        self.safety, self.estimator = ctrl.safety, ctrl.estimator
        self.t_raise: float | None = None

    def reset(self, x0) -> None:
        self.ctrl.reset(x0)

    def step(self, t, m):
        if self.t_raise is not None and t >= self.t_raise:
            self.t_raise = None
            raise RuntimeError("injected controller exception")
        return self.ctrl.step(t, m)

    def prepare(self, t):
        return self.ctrl.prepare(t)

    def retarget(self, ref, t0=0.0):
        self.ctrl.retarget(ref, t0)


def _check_log(path: Path, fault: str, t_fault: float, dt: float, q_lo, q_hi,
               qd_max: float) -> dict:
    """The session log's checks, reading it line by line (the harness must not be what
    the memory figure measures)."""
    margin = math.radians(5.0)
    nq = len(q_lo)
    n = 0
    contiguous = True
    last_run = -1
    x_bad = 0
    events: Counter = Counter()
    end = None
    with path.open() as f:
        for line in f:
            if not line.strip():
                continue
            r = json.loads(line)
            kind = r.get("type")
            if kind == "end":
                end = r
                continue
            if kind != "step":
                continue
            contiguous &= r["k"] == n
            n += 1
            if r["phase"] == "run":
                last_run = r["k"]
            if r.get("event"):
                events[r["event"]] += 1
            if "not finite" in (r.get("message") or ""):
                events["not finite"] += 1
            x = r.get("x_hat")
            if x is not None:
                q, qd = np.array(x[:nq], float), np.array(x[nq:2 * nq], float)
                x_bad += bool(np.any(q < q_lo - margin) | np.any(q > q_hi + margin)
                              | np.any(np.abs(qd) > qd_max + 1e-9) | ~np.all(np.isfinite(x)))
    ok_fault = True
    if fault in STOPPING:
        # The last run record is the step of the fault, or the one before it (a sensor
        # loss is noticed once the reading is older than the age limit).
        k_fault = round(t_fault / dt)
        ok_fault = k_fault - 1 <= last_run <= k_fault + math.ceil(0.3 / dt)
    return {"records": n, "contiguous": contiguous, "end": end is not None,
            "stop_reason": end["stop_reason"] if end else None,
            "end_path": end.get("end_path") if end else None,
            "end_s": end.get("end_s") if end else None,
            "end_peak_true_speed_rad_s": end.get("end_peak_true_speed_rad_s") if end else None,
            "fault_logged": ok_fault, "estimate_out_of_bounds": x_bad,
            "events": dict(events)}


KILLED_CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from emsmpc.controllers.base import Status
    from emsmpc.controllers.safety import SafetyLayer
    from emsmpc.devices import GuardedStimulator
    from emsmpc.devices.guardian import GuardianSpec
    from emsmpc.ocp.problems import k1
    from emsmpc.runtime import MonotonicClock, Runner, RunnerSettings, SimulatedPlantSource

    p = k1()
    m = p.model

    class Holding:
        # Its death is the subject, not its control: a steady 0.3 on both groups
        # through the safety layer (building the RTI controller would double the cost).
        name = "holding"
        def __init__(self):
            self.safety = SafetyLayer.for_problem(p)
            self.u = np.zeros(self.safety.nu)
        def reset(self, x0):
            pass
        def step(self, t, meas):
            self.u, _ = self.safety.limit(np.full(self.safety.nu, 0.3), self.u)
            return self.safety.command(self.u, Status.OK)

    stim = GuardedStimulator(GuardianSpec(profile=m.device), log_path=sys.argv[2])
    print("ready", flush=True)
    # Misses are not this test's subject (a loaded machine makes some): only the kill
    # ends the session.
    Runner(p, Holding(), stim, SimulatedPlantSource(p), MonotonicClock(), sys.argv[1],
           RunnerSettings(duration_s=60.0, max_consecutive_misses=10**6)).run()
""")


def runner_restart(tmp: Path, i: int, t_kill: float) -> dict:
    """A real-time runner in a child process, SIGKILLed ``t_kill`` s into its session:
    when did the guardian send Stop, and how complete is the session log?"""
    log, glog = tmp / f"killed-{i}.jsonl", tmp / f"guardian-{i}.jsonl"
    script = tmp / "killed_child.py"
    script.write_text(KILLED_CHILD)
    with (tmp / f"killed-{i}.stderr").open("w") as err:
        child = subprocess.Popen([sys.executable, str(script), str(log), str(glog)],
                                 stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        child.stdout.readline()  # "ready": the stimulator is built
        give_up = time.monotonic() + 60.0
        n_lines = 0
        pos = 0
        while time.monotonic() < give_up and child.poll() is None:  # t_kill s of session
            if log.exists():
                with log.open("rb") as f:  # only what was added: one line per record
                    f.seek(pos)
                    chunk = f.read()
                pos += len(chunk)
                n_lines += chunk.count(b"\n")
                if (n_lines - 1) * 0.02 >= t_kill:  # the header, then one line per step
                    break
            time.sleep(0.005)
        t_kill_wall = time.time()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    deadline = time.monotonic() + 5.0
    stop = None
    state_at_kill = None
    while time.monotonic() < deadline and stop is None:
        if glog.exists():
            for line in glog.read_text().splitlines():
                ev = json.loads(line)
                if ev.get("event") == "state" and ev.get("t", 0) < t_kill_wall:
                    state_at_kill = ev.get("to_state")
                if ev.get("event") == "stop" and ev.get("t", 0) >= t_kill_wall - 1e-3:
                    stop = ev
                    break
        time.sleep(0.01)
    lines = []
    for x in log.read_text().splitlines():
        try:
            lines.append(json.loads(x))
        except json.JSONDecodeError:  # the line being written at the kill
            pass
    steps = [r for r in lines if r.get("type") == "step"]
    # Deadlines that passed after the last logged step and before the kill: the step
    # running at the kill is one (its record was not written yet); more is a lost record.
    if steps:
        last = steps[-1]
        due = last["wall"] - last["end_s"]  # the last logged step's deadline
        missing = math.floor((t_kill_wall - due) / 0.02)
    else:
        missing = None
    stimulating = state_at_kill == "stimulating"
    return {"stop_reason": "killed (no end record)" if stimulating else (
                f"not stimulating at the kill ({state_at_kill})"),
            "end_path": "guardian's Stop" if stop is not None else "no Stop seen",
            "stimulating_at_kill": stimulating,
            "kill_to_stop_ms": None if stop is None else 1e3 * (stop["t"] - t_kill_wall),
            "stop_acknowledged": None if stop is None else stop.get("acknowledged"),
            "records": len(steps),
            "last_record_before_kill_ms": 1e3 * (t_kill_wall - steps[-1]["wall"])
            if steps else None,
            "records_missing_at_kill": missing,
            "contiguous": [r["k"] for r in steps] == list(range(len(steps))),
            "session_s": len(steps) * 0.02}


def soak(minutes: float, session_s: float, seed: int, tmp: Path) -> dict:
    rng = np.random.default_rng(seed)
    k1 = problems.k1()
    ctrl = RtiController(k1, qp="osqp")
    wrapped = FaultyController(ctrl)
    qd_max = float(np.max(speed_bounds(ctrl.estimator.model)))
    stim = CheckedStimulator(k1, ctrl.safety)
    rows, rss = [], []
    total = 0.0
    escaped = 0
    t_start = time.perf_counter()
    i = 0
    while total < minutes * 60.0 - 1e-9 or i < len(FAULTS):  # at least one cycle
        fault = FAULTS[i % len(FAULTS)]
        t_fault = float(rng.uniform(0.2, 0.8) * session_s)
        if fault == "runner_restart":
            t_kill = min(t_fault, 4.0)
            r = runner_restart(tmp, i, t_kill)
            rows.append({"i": i, "fault": fault, "t_fault_s": t_kill, **r})
            total += r["session_s"]
            i += 1
            print(f"[{total / 60:5.1f} / {minutes:g} min] session {i}: runner killed, Stop "
                  f"{r['kill_to_stop_ms']} ms later", flush=True)
            continue
        if fault == "device_timeout":
            stim.inject("timeout", after=round(t_fault / k1.dt))
        wrapped.t_raise = t_fault if fault == "controller_exception" else None
        src = FaultySource(SimulatedPlantSource(k1, seed=i), fault, t_fault, k1.dt)
        log = tmp / f"s{i}.jsonl"
        runner = Runner(k1, wrapped, stim, src, VirtualClock(), log,
                        RunnerSettings(duration_s=session_s))
        before = (stim.out_of_bounds, stim.after_stop)
        try:
            res = runner.run()
            reason, path = res.stop_reason.value, res.end_path.value
        except (Exception, KeyboardInterrupt) as exc:  # must not happen
            escaped += 1
            reason, path = f"escaped: {exc!r}", None
        stim._failure = None  # an injection that did not fire
        chk = _check_log(log, fault, t_fault, k1.dt, k1.q_min, k1.q_max, qd_max)
        expected = STOPPING.get(fault, ("completed", "lowered"))
        row = {"i": i, "fault": fault, "t_fault_s": t_fault, "stop_reason": reason,
               "end_path": path, "expected": list(expected),
               "as_expected": (reason, path) == expected or (
                   expected[0] == "completed" and reason == "completed"
                   and path in ("lowered", "at_rest")),
               "out_of_bounds": stim.out_of_bounds - before[0],
               "after_stop": stim.after_stop - before[1], **chk}
        log.unlink()
        rows.append(row)
        total += chk["records"] * k1.dt
        rss.append((total, *_rss_sample()))
        i += 1
        print(f"[{total / 60:5.1f} / {minutes:g} min] session {i}: {fault} at "
              f"{t_fault:.1f} s -> {reason}, {path}; out of bounds {row['out_of_bounds']}, "
              f"after stop {row['after_stop']}; RSS {rss[-1][1]:.0f} MB ({rss[-1][2]:.0f} MB "
              f"trimmed)", flush=True)
    wall = time.perf_counter() - t_start
    r = np.array(rss)
    # Growth after the first full cycle of fault classes (the caches warm up in it).
    warm = min(len(FAULTS) - 2, len(r) - 1)
    growth = float(r[-1, 1] - r[warm, 1]) if len(r) > 1 else 0.0
    growth_trimmed = float(r[-1, 2] - r[warm, 2]) if len(r) > 1 else 0.0
    # The trend of the trimmed figure after the first cycle, MB per hour of sessions.
    tail = r[warm:]
    trend = (float(np.polyfit(tail[:, 0] / 3600.0, tail[:, 2], 1)[0])
             if len(tail) > 2 and np.all(np.isfinite(tail[:, 2])) else math.nan)
    kills = [x for x in rows if x["fault"] == "runner_restart"]
    inproc = [x for x in rows if x["fault"] != "runner_restart"]
    return {
        "session_time_s": total, "sessions": len(rows), "wall_s": wall,
        "sends_checked": stim.checked,
        "out_of_bounds": sum(x["out_of_bounds"] for x in inproc),
        "updates_after_stop": sum(x["after_stop"] for x in inproc),
        "exceptions_escaped": escaped,
        "logs_incomplete": sum(not (x["contiguous"] and x["end"] and x["fault_logged"])
                               for x in inproc)
        + sum(not x["contiguous"] or x["records_missing_at_kill"] is None
              or x["records_missing_at_kill"] > 1 for x in kills if x["stimulating_at_kill"]),
        "not_as_expected": sum(not x["as_expected"] for x in inproc),
        "estimate_out_of_bounds": sum(x["estimate_out_of_bounds"] for x in inproc),
        "nan_sessions": sum(x["fault"] == "nan" for x in inproc),
        "nan_sessions_one_reentry": sum(x["events"].get("reentry", 0) == 1
                                        for x in inproc if x["fault"] == "nan"),
        "not_finite_steps": sum(x["events"].get("not finite", 0) for x in inproc),
        "kills": len(kills),
        "kills_while_stimulating": sum(x["stimulating_at_kill"] for x in kills),
        "kills_without_stop": sum(x["stimulating_at_kill"] and x["kill_to_stop_ms"] is None
                                  for x in kills),
        "kill_to_stop_ms": [x["kill_to_stop_ms"] for x in kills if x["stimulating_at_kill"]],
        "rss_mb": r.tolist(), "rss_growth_mb": growth,
        "rss_trimmed_growth_mb": growth_trimmed, "rss_trimmed_trend_mb_per_h": trend,
        "per_fault": {f: Counter((x.get("stop_reason"), x.get("end_path"))
                                 for x in rows if x["fault"] == f).most_common()
                      for f in FAULTS},
        "rows": rows,
    }


def plot(res: dict, path: Path) -> Path | None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ModuleNotFoundError:
        return None
    s = res["soak"]
    r = np.array(s["rss_mb"])
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    a.plot(r[:, 0] / 60, r[:, 1], ".-", label="resident")
    a.plot(r[:, 0] / 60, r[:, 2], ".-", label="resident after malloc_trim (in use)")
    a.set_ylabel("memory (MB)")
    a.legend(loc="lower right", fontsize=8)
    a.set_title(f"fault soak: {s['sessions']} sessions, {s['session_time_s'] / 60:.0f} min of "
                f"session time; growth after the first cycle {s['rss_growth_mb']:.1f} MB "
                f"({s['rss_trimmed_growth_mb']:.1f} MB in use)", fontsize=10)
    a.grid(alpha=0.3)
    t = 0.0
    for row in s["rows"]:
        dur = row.get("records", 0) * 0.02
        colour = "tab:green" if row.get("as_expected", True) else "tab:red"
        b.barh(FAULTS.index(row["fault"]), dur / 60, left=t / 60, color=colour, height=0.6)
        t += dur
    b.set_yticks(range(len(FAULTS)), FAULTS)
    b.set_xlabel("session time (min)")
    b.set_title("sessions by fault class (green: ended as expected)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(res: dict, path: Path) -> None:
    s = res["soak"]
    kill = [x for x in s["kill_to_stop_ms"] if x is not None]
    out = ["# Fault soak: every way a session ends", "", res["machine"]["platform"], "",
           f"K1, RTI (OSQP), simulated plant and stimulator, virtual clock; {s['sessions']} "
           f"sessions, {s['session_time_s'] / 60:.1f} min of session time in "
           f"{s['wall_s'] / 60:.1f} min of wall time; every fault class in turn.", "",
           "| check | result |", "|---|---|",
           f"| commands out of bounds at the device (of {s['sends_checked']}) | "
           f"{s['out_of_bounds']} |",
           f"| updates after Stop | {s['updates_after_stop']} |",
           f"| exceptions escaping the runner | {s['exceptions_escaped']} |",
           f"| session logs incomplete (or not within one sample of the fault) | "
           f"{s['logs_incomplete']} |",
           f"| sessions that did not end as their fault class should | {s['not_as_expected']} |",
           f"| estimate records outside the range of motion + 5 deg or the speed bound | "
           f"{s['estimate_out_of_bounds']} |",
           f"| NaN sessions with exactly one named re-entry | {s['nan_sessions_one_reentry']} "
           f"of {s['nan_sessions']} |",
           f"| steps whose message says something was not finite | {s['not_finite_steps']} |",
           f"| memory growth after the first cycle: resident / in use (after malloc_trim) | "
           f"{s['rss_growth_mb']:.1f} MB / {s['rss_trimmed_growth_mb']:.1f} MB (trend "
           f"{s['rss_trimmed_trend_mb_per_h']:+.1f} MB per hour) |",
           "| runner killed while stimulating: guardian's Stop after the kill, ms (median / "
           "max, n) | "
           + (f"{np.median(kill):.1f} / {np.max(kill):.1f}, {len(kill)} |" if kill else "n/a |"),
           f"| runner killed while stimulating, no Stop seen within 5 s | "
           f"{s['kills_without_stop']} of {s['kills_while_stimulating']} (killed: "
           f"{s['kills']}) |",
           "", "| fault | how the sessions ended (stop reason, end path: count) |",
           "|---|---|"]
    for f, ends in s["per_fault"].items():
        out.append(f"| {f} | " + "; ".join(f"{a}, {b}: {n}" for (a, b), n in ends) + " |")
    out.append("")
    path.write_text("\n".join(out))


def main() -> int:
    parser = script_parser(__doc__)
    parser.add_argument("--minutes", type=float, default=None)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    minutes = args.minutes or (0.0 if args.quick else 60.0)
    session_s = 3.0 if args.quick else 60.0
    with tempfile.TemporaryDirectory() as d:
        res = {"machine": machine_info(), "quick": args.quick,
               "soak": soak(minutes, session_s, args.seed, Path(d))}
    stem = "fault_soak_quick" if args.quick else "fault_soak"
    plot(res, args.out / f"{stem}.png")
    write_results(res, args.out, "fault_soak", args.quick, markdown)
    s = res["soak"]
    bad = (s["out_of_bounds"] or s["updates_after_stop"] or s["exceptions_escaped"]
           or s["logs_incomplete"] or s["kills_without_stop"]
           or not s["rss_trimmed_growth_mb"] < 10.0)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

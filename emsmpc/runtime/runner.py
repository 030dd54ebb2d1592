"""The real-time runner: a fixed-rate loop on absolute deadlines, with a safe stop on
every exit path.

    runner = Runner(problem, controller, stimulator, source, MonotonicClock(),
                    "out/session.jsonl", RunnerSettings(duration_s=60.0))
    result = runner.run()          # SessionResult: stop reason, steps, misses, timings

Start-up check, before any current flows (a failure is a :class:`StartupError`, and
nothing is sent): the stimulator's groups are the controller's (and, when given, the
subject's electrodes are exactly those groups), one distinct channel each; the
stimulator opens and accepts the configuration; the source gives a valid reading
within ``startup_timeout_s``.

Step k runs at the deadline t_k = t0 + k dt of the clock (sleeping *until* it, so a
late step does not shift the later ones): read the source; stop if its newest fresh
reading is older than ``max_sensor_age_s``; ``controller.step(k dt, measurement)``;
``stimulator.send``; ``source.apply`` (the simulated plant feels what was sent);
``controller.prepare((k+1) dt)`` if the controller has one; one log record. A step is
*late* (a deadline miss) when its command went out more than ``budget_s`` after t_k;
``max_consecutive_misses`` late steps in a row stop the session.

Stopping (:class:`StopReason`): at the end of the duration, on Ctrl-C (SIGINT; a second
one skips the ramp), on SIGTERM, on a :class:`~emsmpc.devices.base.DeviceError`, on
stale sensors, when a recording runs out, on repeated deadline misses, and on an
exception from the controller. In every case but the normal end, the output ramps to
zero from the last command sent, one :meth:`SafetyLayer.ramp_down` sample per step on
the same schedule (a device that fails during the ramp is stopped at once), then
``stimulator.stop()`` and ``close()`` always run. The reason is in the result and the
log's last line.
"""

from __future__ import annotations

import math
import signal
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.controllers.base import Command, Controller, Status
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.devices.base import DeviceError, SendResult, Stimulator, StimulatorConfig
from emsmpc.errors import ConfigError, EmsmpcError
from emsmpc.models.chain import HIP_CONVENTION
from emsmpc.ocp.problems import Problem, samples_for
from emsmpc.runtime.clock import Clock
from emsmpc.runtime.session_log import LOG_FORMAT, LOG_VERSION, SessionLogWriter
from emsmpc.runtime.sources import Source
from emsmpc.sensing.measurement import Measurement


class StartupError(EmsmpcError):
    """The start-up check refused the session; no current flowed. The message names
    what did not match or answer."""


class StopReason(str, Enum):
    """Why a session ended."""

    COMPLETED = "completed"  # the duration ran out (no ramp: the plan ends there)
    INTERRUPTED = "interrupted"  # Ctrl-C (SIGINT, KeyboardInterrupt)
    SIGTERM = "sigterm"
    DEVICE_ERROR = "device_error"
    STALE_SENSOR = "stale_sensor"
    SOURCE_ENDED = "source_ended"
    DEADLINE_MISSES = "deadline_misses"
    CONTROLLER_ERROR = "controller_error"


@dataclass(frozen=True)
class RunnerSettings:
    """How the runner runs (validated at construction).

    Attributes:
        duration_s: s, session length (rounded to whole samples).
        max_sensor_age_s: s, > 0, the session stops when the newest fresh reading is
            older than this.
        budget_s: s, > 0, a command sent later than this after its deadline is a miss;
            None: one sample, dt.
        max_consecutive_misses: >= 1, this many late steps in a row stop the session.
        startup_timeout_s: s, >= 0, how long the start-up check waits for a reading.
        handle_signals: install SIGINT/SIGTERM handlers (main thread only).
    """

    duration_s: float = 60.0
    max_sensor_age_s: float = 0.1
    budget_s: float | None = None
    max_consecutive_misses: int = 5
    startup_timeout_s: float = 1.0
    handle_signals: bool = True

    def __post_init__(self) -> None:
        for name in ("max_sensor_age_s", *(("budget_s",) if self.budget_s is not None else ())):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"runner setting {name} must be a number > 0 s, got {v!r}")
        if not (isinstance(self.max_consecutive_misses, int) and self.max_consecutive_misses >= 1):
            raise ConfigError(f"runner setting max_consecutive_misses must be an integer >= 1, "
                              f"got {self.max_consecutive_misses!r}")
        if not self.startup_timeout_s >= 0:
            raise ConfigError(f"runner setting startup_timeout_s must be >= 0 s, got "
                              f"{self.startup_timeout_s!r}")


@dataclass
class SessionResult:
    """What a session did.

    Attributes:
        stop_reason, message: why it ended, in words.
        steps: control steps run (one log record each); ramp_steps: ramp samples after.
        misses: late steps (command sent more than budget_s after its deadline).
        max_run_of_misses: the longest run of consecutive misses.
        session_time_s: s of clock time from the first deadline to the stop.
        wall_time_s: s of real time the run took.
        send_offset_s: (steps,) s, command send time minus its deadline (the jitter).
        log_path: the session log.
        last_u: (nu,) the last intensity sent (0 after a ramp).
    """

    stop_reason: StopReason
    message: str
    steps: int
    ramp_steps: int
    misses: int
    max_run_of_misses: int
    session_time_s: float
    wall_time_s: float
    send_offset_s: np.ndarray
    log_path: Path
    last_u: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def jitter(self) -> dict[str, float]:
        """Send time minus deadline, s: median, p99, max (NaN without steps)."""
        x = self.send_offset_s
        if x.size == 0:
            return {"median": math.nan, "p99": math.nan, "max": math.nan}
        return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
                "max": float(np.max(x))}


class _StopError(Exception):
    """Inside the loop: stop with this reason."""

    def __init__(self, reason: StopReason, message: str) -> None:
        super().__init__(message)
        self.reason, self.message = reason, message


class Runner:
    """The real-time loop (module docstring).

    Args:
        problem: the problem the controller solves (dt, reference, names, x0).
        controller: ``reset``, ``step`` (and optionally ``prepare``, ``safety``).
        stimulator: a :class:`~emsmpc.devices.base.Stimulator`; the runner opens,
            configures, stops and closes it.
        source: a :class:`~emsmpc.runtime.sources.Source`.
        clock: a :class:`~emsmpc.runtime.clock.Clock`.
        log_path: the session log (JSON lines, :mod:`emsmpc.runtime.session_log`).
        settings: :class:`RunnerSettings`.
        electrodes: the subject's electrode groups (``Subject.electrodes``), checked
            against the controller's groups; None: not checked.
        channels: (nu,) device channel per group, 1-based; default 1..nu.
        progress: called with every step's log record (dict), e.g. a
            :class:`~emsmpc.runtime.progress.ProgressPrinter`.
        meta: extra header entries for the log.
    """

    def __init__(
        self,
        problem: Problem,
        controller: Controller,
        stimulator: Stimulator,
        source: Source,
        clock: Clock,
        log_path: str | Path,
        settings: RunnerSettings | None = None,
        *,
        electrodes: Sequence[str] | None = None,
        channels: Sequence[int] | None = None,
        progress: Callable[[dict[str, Any]], None] | None = None,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.problem, self.controller, self.stimulator = problem, controller, stimulator
        self.source, self.clock = source, clock
        self.log_path = Path(log_path)
        self.settings = settings or RunnerSettings()
        self.dt = problem.dt
        self.K = samples_for(self.settings.duration_s, self.dt, "duration_s")
        self.budget_s = self.settings.budget_s or self.dt
        m = problem.model
        self.groups = tuple(m.stimulated)
        self.safety: SafetyLayer = getattr(controller, "safety", None) or SafetyLayer(
            SafetyLimits(), m.stimulated, m.device, problem.q_min, problem.q_max,
            m.free_joints)
        self.electrodes = None if electrodes is None else tuple(electrodes)
        self.channels = tuple(range(1, len(self.groups) + 1)) if channels is None else tuple(
            int(c) for c in channels)
        self.config = StimulatorConfig(groups=tuple(self.safety.group_names),
                                       channels=self.channels,
                                       frequency_hz=float(m.device.frequency_hz),
                                       mode=m.device.mode)
        self.progress = progress
        self.meta = dict(meta or {})
        self._request: tuple[StopReason, str] | None = None

    # ------------------------------------------------------------------ start-up

    def check_groups(self) -> None:
        """StartupError unless the stimulator's groups, the controller's, the problem's
        and (if given) the subject's electrodes agree, one distinct channel >= 1 each."""
        ctrl = tuple(self.safety.group_names)
        if ctrl != self.groups:
            raise StartupError(f"the controller's groups {list(ctrl)} are not the problem's "
                               f"stimulated groups {list(self.groups)}")
        if self.electrodes is not None and set(self.electrodes) != set(ctrl):
            missing = sorted(set(ctrl) - set(self.electrodes))
            extra = sorted(set(self.electrodes) - set(ctrl))
            raise StartupError(
                f"the subject's electrodes {list(self.electrodes)} do not match the "
                f"controller's groups {list(ctrl)} (no electrode on {missing}, electrodes "
                f"the controller does not drive: {extra}); no current flows")
        ch = self.channels
        if len(ch) != len(ctrl) or len(set(ch)) != len(ch) or min(ch) < 1:
            raise StartupError(f"channels {list(ch)} must be {len(ctrl)} distinct numbers >= 1, "
                               f"one per group {list(ctrl)}")

    def _startup(self) -> Measurement:
        self.check_groups()
        try:
            self.stimulator.open()
            self.stimulator.configure(self.config)
        except DeviceError as exc:
            raise StartupError(f"the stimulator {self.stimulator.name!r} did not answer or "
                               f"refused the configuration: {exc}") from None
        t_give_up = self.clock.now() + self.settings.startup_timeout_s
        while True:
            meas = self.source.read(0.0)
            if meas is not None and self.source.fresh:
                problem = self.safety.measurement_problem(meas, float(meas.t))
                if problem is None:
                    return meas
                why = problem[1]
            else:
                why = "no reading"
            if self.clock.now() >= t_give_up:
                raise StartupError(f"the source {self.source.name!r} gave no valid reading "
                                   f"within {self.settings.startup_timeout_s:g} s: {why}")
            self.clock.sleep_until(self.clock.now() + min(self.dt, 0.01))

    # ------------------------------------------------------------------- signals

    def _install(self) -> list[tuple[int, Any]]:
        if not (self.settings.handle_signals
                and threading.current_thread() is threading.main_thread()):
            return []
        saved = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            saved.append((sig, signal.signal(sig, self.handle_signal)))
        return saved

    def handle_signal(self, signum: int, frame: object = None) -> None:
        """SIGTERM: stop at the next step with a ramp. SIGINT: the same; a second SIGINT
        raises KeyboardInterrupt (the ramp is cut short, the stimulator still stops)."""
        if signum == signal.SIGINT:
            if self._request is not None and self._request[0] is StopReason.INTERRUPTED:
                raise KeyboardInterrupt
            self._request = (StopReason.INTERRUPTED, "Ctrl-C (SIGINT)")
        else:
            self._request = (StopReason.SIGTERM, f"signal {signal.Signals(signum).name}")

    # ---------------------------------------------------------------------- loop

    def _header(self, t0_wall: float) -> dict[str, Any]:
        p, m = self.problem, self.problem.model
        return {
            "type": "header", "format": LOG_FORMAT, "version": LOG_VERSION,
            "problem": p.name, "description": p.description,
            "controller": getattr(self.controller, "name", type(self.controller).__name__),
            "joint_names": list(m.free_joints), "group_names": list(self.groups),
            "hip_convention": HIP_CONVENTION, "locked": dict(m.locked),
            "dt": self.dt, "q_min": p.q_min, "q_max": p.q_max,
            "thresholds": [m.muscles[g].u_thr for g in self.groups],
            "device": asdict(m.device), "channels": list(self.channels),
            "frequency_hz": self.config.frequency_hz, "source": self.source.name,
            "stimulator": self.stimulator.name, "budget_s": self.budget_s,
            "max_sensor_age_s": self.settings.max_sensor_age_s, "steps_planned": self.K,
            "wall_start": t0_wall, **self.meta,
        }

    def _q_ref(self, ts: float) -> np.ndarray:
        q_ref = self.problem.reference(np.array([ts]))[0]
        return np.asarray(q_ref, dtype=float).reshape(-1)

    def _estimate(self) -> list[float] | None:
        x = getattr(getattr(self.controller, "estimator", None), "x", None)
        return None if x is None else np.asarray(x, dtype=float).ravel().tolist()

    def _record(self, k: int, phase: str, meas: Measurement | None, cmd: Command,
                res: SendResult | None, times: dict[str, float], late: bool,
                misses: int, truth: dict[str, list[float]] | None) -> dict[str, Any]:
        ts = k * self.dt
        nq = len(self.problem.model.free_joints)
        q = meas.q if meas is not None else np.full(nq, np.nan)
        qd = meas.qd if meas is not None else np.full(nq, np.nan)
        rec: dict[str, Any] = {
            "type": "step", "k": k, "t": ts, "phase": phase,
            "t_meas": None if meas is None else float(meas.t),
            "fresh": bool(self.source.fresh), "age_s": self.source.age(ts),
            "q": q, "qd": qd, "q_ref": self._q_ref(ts),
            "u": cmd.u, "current_ma": cmd.current_ma, "pulse_width_us": cmd.pulse_width_us,
            "charge_uc": cmd.charge_uc, "status": cmd.status.value,
            "fallback": cmd.fallback_reason.value if cmd.fallback_reason else None,
            "solve_time_s": cmd.solve_time_s, "prep_time_s": cmd.prep_time_s,
            "feedback_time_s": cmd.feedback_time_s, "latency_s": cmd.latency_s,
            "sent": res is not None,
            "send_latency_s": res.latency_s if res is not None else None,
            "acknowledged": res.acknowledged if res is not None else None,
            **times, "late": late, "misses": misses, "wall": time.time(),
        }
        if cmd.message:
            rec["message"] = cmd.message
        x_hat = self._estimate()
        if x_hat is not None:
            rec["x_hat"] = x_hat
        if truth is not None:
            rec["true"] = truth
        return rec

    def _truth(self) -> dict[str, list[float]] | None:
        """The simulated plant's true state now (a source with ``truth()``), else None."""
        truth = getattr(self.source, "truth", None)
        return None if truth is None else truth()

    def run(self) -> SessionResult:
        """Start-up check, the loop, the safe stop; see the module docstring."""
        wall0 = time.perf_counter()
        self._request = None
        log = SessionLogWriter(self.log_path)
        try:
            log.write(self._header(time.time()))
            try:
                self._startup()
            except StartupError as exc:
                log.write({"type": "end", "stop_reason": "startup_failed",
                           "message": str(exc), "steps": 0})
                self._safe_stop()
                raise
            self.controller.reset(self.problem.x0)
            saved = self._install()
            try:
                return self._loop(log, wall0)
            finally:
                for sig, handler in saved:
                    signal.signal(sig, handler)
        finally:
            log.close()

    def _safe_stop(self) -> None:
        for call in (self.stimulator.stop, self.stimulator.close):
            try:
                call()
            except Exception:
                pass

    def _loop(self, log: SessionLogWriter, wall0: float) -> SessionResult:
        clock, dt = self.clock, self.dt
        nu = len(self.groups)
        prepare = getattr(self.controller, "prepare", None)
        u_sent = np.zeros(nu)
        offsets: list[float] = []
        misses = run = longest = 0
        reason, message = StopReason.COMPLETED, f"completed {self.K} steps"
        k = 0
        t0 = clock.now()
        try:
            try:
                while k < self.K:
                    deadline = t0 + k * dt
                    clock.sleep_until(deadline)
                    if self._request is not None:
                        raise _StopError(*self._request)
                    ts = k * dt
                    t_start = clock.now()
                    meas = self.source.read(ts)
                    truth = self._truth()
                    age = self.source.age(ts)
                    ended = self.source.finished and not self.source.fresh
                    if meas is None or ended or not age <= self.settings.max_sensor_age_s:
                        what = "the recording ran out" if ended else (
                            f"no fresh reading for {age:.3g} s")
                        raise _StopError(StopReason.SOURCE_ENDED if ended
                                         else StopReason.STALE_SENSOR,
                                    f"{self.source.name}: {what} (max "
                                    f"{self.settings.max_sensor_age_s:g} s) at t = {ts:.2f} s")
                    try:
                        cmd = self.controller.step(ts, meas)
                    except Exception as exc:
                        raise _StopError(StopReason.CONTROLLER_ERROR,
                                    f"controller raised at t = {ts:.2f} s: {exc!r}\n"
                                    + traceback.format_exc(limit=3)) from None
                    t_send = clock.now()
                    try:
                        res = self.stimulator.send(cmd, ts)
                    except DeviceError as exc:
                        raise _StopError(StopReason.DEVICE_ERROR,
                                         f"at t = {ts:.2f} s: {exc}") from None
                    t_sent = clock.now()
                    u_sent = np.asarray(cmd.u, dtype=float).copy()
                    self.source.apply(u_sent, ts)
                    offset = t_sent - deadline
                    offsets.append(offset)
                    late = offset > self.budget_s
                    misses += late
                    run = run + 1 if late else 0
                    longest = max(longest, run)
                    if prepare is not None and k + 1 < self.K:
                        prepare((k + 1) * dt)
                    times = {"start_s": t_start - deadline, "send_s": t_send - deadline,
                             "sent_s": offset, "end_s": clock.now() - deadline}
                    rec = self._record(k, "run", meas, cmd, res, times, late, misses, truth)
                    log.write(rec)
                    if self.progress is not None:
                        self.progress(rec)
                    k += 1
                    if run >= self.settings.max_consecutive_misses:
                        raise _StopError(StopReason.DEADLINE_MISSES,
                                    f"{run} consecutive deadline misses (budget "
                                    f"{1e3 * self.budget_s:.1f} ms) at t = {ts:.2f} s")
            except KeyboardInterrupt:
                raise _StopError(StopReason.INTERRUPTED, "Ctrl-C (KeyboardInterrupt)") from None
        except _StopError as stop:
            reason, message = stop.reason, stop.message
        ramp_steps = 0
        if reason is not StopReason.COMPLETED:
            u_sent, ramp_steps = self._ramp(log, t0, k, u_sent, misses)
        self._safe_stop()
        session_time = clock.now() - t0
        log.write({"type": "end", "stop_reason": reason.value, "message": message,
                   "steps": k, "ramp_steps": ramp_steps, "misses": misses,
                   "max_run_of_misses": longest, "session_time_s": session_time,
                   "last_u": u_sent})
        return SessionResult(reason, message, k, ramp_steps, misses, longest, session_time,
                             time.perf_counter() - wall0, np.array(offsets), self.log_path,
                             u_sent)

    def _ramp(self, log: SessionLogWriter, t0: float, k: int, u: np.ndarray, misses: int
              ) -> tuple[np.ndarray, int]:
        """Ramp from u to zero on the schedule from step k; (last u sent, samples)."""
        n = 0
        try:
            while True:
                u = self.safety.ramp_down(u)
                cmd = self.safety.command(u, Status.FALLBACK_RAMP, None,
                                          message="runner stop: ramp to zero")
                deadline = t0 + (k + n) * self.dt
                self.clock.sleep_until(deadline)
                ts = (k + n) * self.dt
                try:
                    meas, truth = self.source.read(ts), self._truth()
                except Exception:
                    meas, truth = None, None
                try:
                    res = self.stimulator.send(cmd, ts)
                except DeviceError:
                    log.write(self._record(k + n, "ramp", meas, cmd, None, {}, False, misses,
                                           truth))
                    return u, n + 1
                try:
                    self.source.apply(cmd.u, ts)
                except Exception:
                    pass
                offset = self.clock.now() - deadline
                log.write(self._record(k + n, "ramp", meas, cmd, res, {"sent_s": offset},
                                       False, misses, truth))
                n += 1
                if not np.any(u > 0):
                    return u, n
        except KeyboardInterrupt:  # a second Ctrl-C: stop now (the caller stops)
            return u, n


__all__ = ["Runner", "RunnerSettings", "SessionResult", "StartupError", "StopReason"]

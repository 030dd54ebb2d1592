"""The real-time runner: a fixed-rate loop on absolute deadlines, with a safe stop on
every exit path.

    runner = Runner(problem, controller, stimulator, source, MonotonicClock(),
                    "out/session.jsonl", RunnerSettings(duration_s=60.0))
    result = runner.run()          # SessionResult: stop reason, steps, misses, timings

Start-up check, before any current flows (a failure is a :class:`StartupError`, and
nothing is sent): the stimulator's groups are the controller's (and, when given, the
subject's electrodes are exactly those groups), one distinct channel each; the
stimulator's profile and limits equal the safety layer's, and the ages and frequency
are consistent (:mod:`emsmpc.runtime.startup`); the source gives a valid reading within
``startup_timeout_s``; the controller is reset from that reading
(:meth:`Runner.start_state`, not the problem's x0); the stimulator opens and accepts
the configuration (last, just before the loop).

One safety layer (:attr:`Runner.safety`: the controller's own, else
:meth:`SafetyLayer.for_problem`) limits every command sent, in every phase
(:func:`emsmpc.runtime.guard.limit_command`: RoM guard on the measured q, the rate limit
against what was last sent, the bounds and charge, the device units); a step whose u it
changed is logged with ``runner_limited``.

Step k runs at the deadline t_k = t0 + k dt of the clock (sleeping *until* it, so a
late step does not shift the later ones): read the source; stop if its newest fresh
reading is older than ``max_sensor_age_s``; ``controller.step(k dt, measurement)``;
the safety layer; ``stimulator.send``; ``source.apply`` (the simulated plant feels what
was sent);
``controller.prepare((k+1) dt)`` if the controller has one; one log record. A step is
*late* (a deadline miss) when its command went out more than ``budget_s`` after t_k;
``max_consecutive_misses`` late steps in a row stop the session.

Stopping (:class:`StopReason`) and the way out (:class:`EndPath`):

- the end of the duration, Ctrl-C (SIGINT), SIGTERM and :meth:`Runner.request_stop`
  (an operator's stop) **lower** the leg: the controller (``retarget``) tracks a
  :func:`~emsmpc.ocp.references.rest_move` from where the leg is to the rest pose
  (:func:`~emsmpc.ocp.rest.rest_pose`, where the leg stays without stimulation), holds
  it, then each channel's ceiling (:meth:`SafetyLayer.set_ceiling`) falls to zero while
  the controller still holds it. A leg already at rest only ramps out (``at_rest``). A
  second stop, a stale sensor, a controller error or misses during the lowering end it
  with the ramp;
- stale sensors, the end of a recording, repeated deadline misses and an exception from
  the controller **ramp**: the output falls to zero from the last command sent, one
  :meth:`SafetyLayer.ramp_down` sample per step on the same schedule (no trusted
  control is left to lower with);
- a :class:`~emsmpc.devices.base.DeviceError` **cuts**: the backend has sent Stop and
  refuses every later update (stopped means stopped), so nothing more is sent.

``stimulator.stop()`` and ``close()`` always run; what they raise is logged (a warning
and the end record's ``stop_errors``), as are the ramp's failed reads (``errors``). The
reason, the path, its duration and
the peak joint speed during it are in the result and the log's last line.
"""

from __future__ import annotations

import logging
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
from emsmpc.errors import ConfigError
from emsmpc.models.chain import HIP_CONVENTION
from emsmpc.ocp.problems import Problem, samples_for
from emsmpc.ocp.references import rest_move
from emsmpc.ocp.rest import rest_pose
from emsmpc.runtime.clock import Clock
from emsmpc.runtime.guard import limit_command
from emsmpc.runtime.session_log import LOG_FORMAT, LOG_VERSION, SessionLogWriter
from emsmpc.runtime.sources import Source
from emsmpc.runtime.startup import StartupError, check_device, check_timing
from emsmpc.sensing.measurement import Measurement

_log = logging.getLogger(__name__)


class StopReason(str, Enum):
    """Why a session ended."""

    COMPLETED = "completed"  # the duration ran out (the leg is lowered to rest)
    INTERRUPTED = "interrupted"  # Ctrl-C (SIGINT, KeyboardInterrupt)
    SIGTERM = "sigterm"
    OPERATOR = "operator"  # Runner.request_stop (an operator's stop control)
    DEVICE_ERROR = "device_error"
    STALE_SENSOR = "stale_sensor"
    SOURCE_ENDED = "source_ended"
    DEADLINE_MISSES = "deadline_misses"
    CONTROLLER_ERROR = "controller_error"


class EndPath(str, Enum):
    """How a session's stimulation ended (what the leg experienced)."""

    LOWERED = "lowered"  # the controller lowered the leg to the rest pose, then ramped out
    AT_REST = "at_rest"  # the leg was at the rest pose: the stimulation ramped out
    RAMP = "ramp"  # an open-loop ramp to zero from the last command (no trusted control)
    CUT = "cut"  # the device failed: stopped at once, nothing more sent


#: The stops that lower the leg under control: planned, or asked for by a person.
LOWERING_STOPS = frozenset({StopReason.COMPLETED, StopReason.INTERRUPTED,
                            StopReason.SIGTERM, StopReason.OPERATOR})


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
        lower_peak_speed_rad_s: rad/s, > 0, the peak joint speed of the move that lowers
            the leg to rest at the end (0.8 rad/s = 46 deg/s, slower than the exercises'
            own moves: K1 peaks at 0.98 rad/s).
        lower_min_s: s, > 0, the shortest lowering move.
        settle_s: s, >= 0, how long the controller holds the rest pose after the move.
        release_s: s, > 0, then the stimulation's ceiling falls linearly to zero over
            this time while the controller still holds the rest pose.
        rest_tolerance_rad: rad, > 0, a leg this close to the rest pose on every joint
            (and slower than ``rest_speed_rad_s``) is at rest: no lowering needed.
        rest_speed_rad_s: rad/s, > 0.
        min_pulses_per_update: > 0, the start-up check refuses a stimulation frequency
            with fewer pulses than this per sample (frequency_hz * dt); 0.5 admits the
            default 30 Hz profile at 50 Hz updates (0.6 pulses per sample).
    """

    duration_s: float = 60.0
    max_sensor_age_s: float = 0.1
    budget_s: float | None = None
    max_consecutive_misses: int = 5
    startup_timeout_s: float = 1.0
    handle_signals: bool = True
    lower_peak_speed_rad_s: float = 0.8
    lower_min_s: float = 1.0
    settle_s: float = 0.5
    release_s: float = 2.0
    rest_tolerance_rad: float = math.radians(3.0)
    rest_speed_rad_s: float = 0.1
    min_pulses_per_update: float = 0.5

    def __post_init__(self) -> None:
        for name in ("lower_peak_speed_rad_s", "lower_min_s", "release_s", "rest_tolerance_rad",
                     "rest_speed_rad_s", "min_pulses_per_update"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"runner setting {name} must be a number > 0, got {v!r}")
        if not (isinstance(self.settle_s, (int, float)) and math.isfinite(self.settle_s)
                and self.settle_s >= 0):
            raise ConfigError(f"runner setting settle_s must be a number >= 0 s, got "
                              f"{self.settle_s!r}")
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
        end_path: how the stimulation ended (:class:`EndPath`); end_note: in words.
        end_s: s of clock time from the stop to the stimulator's Stop.
        lower_steps: samples of the controlled lowering.
        end_peak_speed_rad_s: rad/s, the largest measured joint speed during the end.
        end_peak_true_speed_rad_s: rad/s, the same for the simulated plant's true
            state (None without one).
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
    end_path: EndPath = EndPath.RAMP
    end_note: str = ""
    end_s: float = 0.0
    lower_steps: int = 0
    end_peak_speed_rad_s: float = 0.0
    end_peak_true_speed_rad_s: float | None = None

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
        limits: the :class:`~emsmpc.controllers.safety.SafetyLimits` of the runner's
            own safety layer (:meth:`SafetyLayer.for_problem`) when the controller has
            none; with a controller's ``safety``, None or equal to its limits (else a
            ConfigError).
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
        limits: SafetyLimits | None = None,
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
        #: The one safety layer every command sent goes through: the controller's own
        #: (the same object, so a limited command passes unchanged), else the problem's.
        own = getattr(controller, "safety", None)
        if own is not None and limits is not None and own.limits != limits:
            raise ConfigError(f"Runner limits {limits!r} differ from the controller's safety "
                              f"limits {own.limits!r}: give one (the controller's layer is "
                              f"the session's)")
        self.safety: SafetyLayer = own or SafetyLayer.for_problem(problem, limits)
        self.electrodes = None if electrodes is None else tuple(electrodes)
        self.channels = tuple(range(1, len(self.groups) + 1)) if channels is None else tuple(
            int(c) for c in channels)
        self.config = StimulatorConfig(groups=tuple(self.safety.group_names),
                                       channels=self.channels,
                                       frequency_hz=float(self.safety.device.frequency_hz),
                                       mode=self.safety.device.mode)
        self.progress = progress
        self.meta = dict(meta or {})
        #: (nq,) rad, the rest pose a planned end lowers the leg to: where the leg stays
        #: without stimulation, near the exercise's start (:func:`emsmpc.ocp.rest.rest_pose`).
        self.rest = rest_pose(problem)
        self.rest_q = self.rest.q
        self._request: tuple[StopReason, str] | None = None
        self._reference: tuple[Any, float] = (problem.reference, 0.0)
        self._phase = "idle"
        self._device_check = ""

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
        """The start-up check (module docstring). The stimulator is opened and configured
        last, just before the first update: a RehaStim2 resets itself after 1.2 s
        without a frame (its watchdog), so nothing slow (the controller's reset, waiting
        for the sensor) may run between the configuration and the loop."""
        self.check_groups()
        self._device_check = check_device(self.stimulator, self.safety)
        check_timing(self.safety, self.settings.max_sensor_age_s, self.dt,
                     self.config.frequency_hz, self.settings.min_pulses_per_update)
        t_give_up = self.clock.now() + self.settings.startup_timeout_s
        while True:
            meas = self.source.read(0.0)
            if meas is not None and self.source.fresh:
                problem = self.safety.measurement_problem(meas, float(meas.t))
                if problem is None:
                    break
                why = problem[1]
            else:
                why = "no reading"
            if self.clock.now() >= t_give_up:
                raise StartupError(f"the source {self.source.name!r} gave no valid reading "
                                   f"within {self.settings.startup_timeout_s:g} s: {why}")
            self.clock.sleep_until(self.clock.now() + min(self.dt, 0.01))
        self.controller.reset(self.start_state(meas))
        try:
            self.stimulator.open()
            self.stimulator.configure(self.config)
        except DeviceError as exc:
            raise StartupError(f"the stimulator {self.stimulator.name!r} did not answer or "
                               f"refused the configuration: {exc}") from None
        return meas

    def start_state(self, meas: Measurement) -> np.ndarray:
        """(nx,) the state a session starts from: q (clipped into [q_min, q_max]) and qd
        of the checked start-up reading, activations 0, fitness 1
        (``problem.model.state``)."""
        p = self.problem
        q = np.clip(np.asarray(meas.q, dtype=float), p.q_min, p.q_max)
        return p.model.state(q=q, qd=np.asarray(meas.qd, dtype=float))

    # ------------------------------------------------------------------- signals

    def _install(self) -> list[tuple[int, Any]]:
        if not (self.settings.handle_signals
                and threading.current_thread() is threading.main_thread()):
            return []
        saved = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            saved.append((sig, signal.signal(sig, self.handle_signal)))
        return saved

    def request_stop(self, message: str = "operator stop") -> None:
        """Stop at the next step along the planned end (the leg lowered to rest, then
        the ramp), as Ctrl-C does; callable from another thread (an operator's control).
        During the lowering it ends the lowering with the open-loop ramp."""
        self._request = (StopReason.OPERATOR, str(message))

    def handle_signal(self, signum: int, frame: object = None) -> None:
        """SIGINT or SIGTERM: stop at the next step along the planned end (lower, then
        ramp). A second one during the lowering ramps out at once; a SIGINT during that
        ramp raises KeyboardInterrupt (the ramp is cut short, the stimulator still
        stops)."""
        if signum == signal.SIGINT:
            if self._phase == "ramp":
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
            "max_sensor_age_s": self.settings.max_sensor_age_s,
            "max_age_s": self.safety.limits.max_age_s, "steps_planned": self.K,
            "wall_start": t0_wall, **self.meta,
        }

    def _q_ref(self, ts: float) -> np.ndarray:
        ref, t_from = self._reference
        q_ref = ref(np.array([ts - t_from]))[0]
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
        event = getattr(cmd, "event", None)
        if event is not None:
            rec["event"] = getattr(event, "value", str(event))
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
        self._reference = (self.problem.reference, 0.0)
        log = SessionLogWriter(self.log_path)
        try:
            log.write(self._header(time.time()))
            try:
                self._startup()
            except StartupError as exc:
                errors = self._safe_stop()
                log.write({"type": "end", "stop_reason": "startup_failed",
                           "message": str(exc), "steps": 0, "stop_errors": errors})
                raise
            saved = self._install()
            try:
                return self._loop(log, wall0)
            finally:
                for sig, handler in saved:
                    signal.signal(sig, handler)
        finally:
            log.close()

    def _safe_stop(self) -> list[str]:
        """Stop, then close the stimulator, whatever either raises; returns the errors
        ("stop: ...", "close: ..."), each also logged as a warning."""
        errors = []
        for what, call in (("stop", self.stimulator.stop), ("close", self.stimulator.close)):
            try:
                call()
            except Exception as exc:
                errors.append(f"{what}: {exc!r}")
                _log.warning("stimulator %s %s raised %r", self.stimulator.name, what, exc)
        return errors

    def _control_step(self, log: SessionLogWriter, t0: float, k: int, phase: str,
                      tally: _Tally, prepare_next: bool) -> None:
        """Step k on its deadline t0 + k dt: read, check, control, send, log. Raises
        _StopError when the session must stop (a request, the sensor, the controller,
        the device, repeated misses)."""
        clock, dt = self.clock, self.dt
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
            what = "the recording ran out" if ended else f"no fresh reading for {age:.3g} s"
            raise _StopError(StopReason.SOURCE_ENDED if ended else StopReason.STALE_SENSOR,
                             f"{self.source.name}: {what} (max "
                             f"{self.settings.max_sensor_age_s:g} s) at t = {ts:.2f} s")
        try:
            asked = self.controller.step(ts, meas)
            if not isinstance(asked, Command):
                raise TypeError(f"step() returned a {type(asked).__name__}, not a Command")
        except Exception as exc:
            raise _StopError(StopReason.CONTROLLER_ERROR,
                             f"controller raised at t = {ts:.2f} s: {exc!r}\n"
                             + traceback.format_exc(limit=3)) from None
        # The RoM guard trusts a valid reading only, as the controllers do: an invalid
        # one (NaN, implausible) already ramps the output down, and guarding on it would
        # cut the current at once instead.
        try:
            valid = self.safety.measurement_problem(meas, float(meas.t)) is None
        except (AttributeError, TypeError, ValueError):
            valid = False
        cmd, runner_limited = limit_command(self.safety, asked, meas.q if valid else None,
                                            tally.u_sent)
        t_send = clock.now()
        try:
            res = self.stimulator.send(cmd, ts)
        except DeviceError as exc:
            raise _StopError(StopReason.DEVICE_ERROR, f"at t = {ts:.2f} s: {exc}") from None
        t_sent = clock.now()
        tally.u_sent = np.asarray(cmd.u, dtype=float).copy()
        self.source.apply(tally.u_sent, ts)
        offset = t_sent - deadline
        tally.offsets.append(offset)
        late = offset > self.budget_s
        tally.misses += late
        tally.run = tally.run + 1 if late else 0
        tally.longest = max(tally.longest, tally.run)
        prepare = getattr(self.controller, "prepare", None)
        if prepare is not None and prepare_next:
            prepare((k + 1) * dt)
        times = {"start_s": t_start - deadline, "send_s": t_send - deadline,
                 "sent_s": offset, "end_s": clock.now() - deadline}
        rec = self._record(k, phase, meas, cmd, res, times, late, tally.misses, truth)
        rec["runner_limited"] = runner_limited
        if runner_limited.any():
            rec["u_requested"] = np.asarray(asked.u, dtype=float)
        q, qd = np.asarray(meas.q, float), np.asarray(meas.qd, float)
        if np.all(np.isfinite(q)) and np.all(np.isfinite(qd)):  # where a lowering starts
            tally.last_q, tally.last_qd = q, qd
        if phase != "run":
            tally.end_speeds(meas.qd, truth)
        log.write(rec)
        if self.progress is not None:
            self.progress(rec)

    def _check_misses(self, tally: _Tally, k: int) -> None:
        """_StopError after ``max_consecutive_misses`` late steps in a row (step k last)."""
        if tally.run >= self.settings.max_consecutive_misses:
            raise _StopError(StopReason.DEADLINE_MISSES,
                             f"{tally.run} consecutive deadline misses (budget "
                             f"{1e3 * self.budget_s:.1f} ms) at t = {k * self.dt:.2f} s")

    def _loop(self, log: SessionLogWriter, wall0: float) -> SessionResult:
        clock = self.clock
        tally = _Tally(u_sent=np.zeros(len(self.groups)))
        reason, message = StopReason.COMPLETED, f"completed {self.K} steps"
        k = 0
        t0 = clock.now()
        self._phase = "run"
        try:
            try:
                while k < self.K:
                    self._control_step(log, t0, k, "run", tally, k + 1 < self.K
                                       or self._lowers(StopReason.COMPLETED))
                    k += 1
                    self._check_misses(tally, k - 1)
            except KeyboardInterrupt:
                raise _StopError(StopReason.INTERRUPTED, "Ctrl-C (KeyboardInterrupt)") from None
        except _StopError as stop:
            reason, message = stop.reason, stop.message
        steps = k
        t_end = clock.now()
        end = self._end(log, t0, k, reason, tally)
        stop_errors = self._safe_stop()
        self._phase = "stopped"
        session_time = clock.now() - t0
        end_s = clock.now() - t_end
        log.write({"type": "end", "stop_reason": reason.value, "message": message,
                   "steps": steps, "lower_steps": end.lower_steps,
                   "ramp_steps": end.ramp_steps, "misses": tally.misses,
                   "max_run_of_misses": tally.longest, "session_time_s": session_time,
                   "last_u": tally.u_sent, "end_path": end.path.value, "end_note": end.note,
                   "end_s": end_s, "end_peak_speed_rad_s": tally.peak_speed,
                   "end_peak_true_speed_rad_s": tally.peak_true_speed,
                   "rest_q": self.rest_q, "device_check": self._device_check,
                   "stop_errors": stop_errors,
                   "ramp_errors": tally.ramp_errors})
        return SessionResult(reason, message, steps, end.ramp_steps, tally.misses,
                             tally.longest, session_time, time.perf_counter() - wall0,
                             np.array(tally.offsets), self.log_path, tally.u_sent,
                             end_path=end.path, end_note=end.note, end_s=end_s,
                             lower_steps=end.lower_steps,
                             end_peak_speed_rad_s=tally.peak_speed,
                             end_peak_true_speed_rad_s=tally.peak_true_speed)

    # ----------------------------------------------------------------- the end

    def _lowers(self, reason: StopReason) -> bool:
        """Whether this stop lowers the leg under control (a planned end or an
        operator's stop, with a controller that can follow another reference)."""
        return reason in LOWERING_STOPS and hasattr(self.controller, "retarget")

    def _end(self, log: SessionLogWriter, t0: float, k: int, reason: StopReason,
             tally: _Tally) -> _End:
        """The way out after the stop at step k (module docstring): lower, ramp or cut."""
        if reason is StopReason.DEVICE_ERROR:
            return _End(EndPath.CUT, "the device failed: stopped at once, nothing more sent")
        self._request = None
        if reason not in LOWERING_STOPS:
            self._phase = "ramp"
            n = self._ramp(log, t0, k, tally)
            return _End(EndPath.RAMP, f"{reason.value}: no trusted control, open-loop ramp",
                        ramp_steps=n)
        if not self._lowers(reason) or tally.last_q is None:
            self._phase = "ramp"
            n = self._ramp(log, t0, k, tally)
            why = ("the controller cannot follow a lowering (no retarget)"
                   if tally.last_q is not None else "no reading to lower from")
            return _End(EndPath.RAMP, why, ramp_steps=n)
        st = self.settings
        q, qd = tally.last_q, tally.last_qd
        if (np.max(np.abs(q - self.rest_q)) <= st.rest_tolerance_rad
                and np.max(np.abs(qd)) <= st.rest_speed_rad_s):
            self._phase = "ramp"
            n = self._ramp(log, t0, k, tally)
            return _End(EndPath.AT_REST, "at the rest pose: ramped out", ramp_steps=n)
        t_from = k * self.dt
        try:
            move = rest_move(self.problem.model.free_joints,
                             np.clip(q, self.problem.q_min, self.problem.q_max), qd,
                             self.rest_q, peak_speed=st.lower_peak_speed_rad_s,
                             min_duration=st.lower_min_s, q_min=self.problem.q_min,
                             q_max=self.problem.q_max)
            self.controller.retarget(move, t_from)  # type: ignore[attr-defined]
        except Exception as exc:  # the end must not raise: ramp out instead
            self._phase = "ramp"
            n = self._ramp(log, t0, k, tally)
            return _End(EndPath.RAMP, f"no lowering ({exc!r}); open-loop ramp", ramp_steps=n)
        self._reference = (move, t_from)
        self._phase = "lower"
        n_hold = math.ceil((move.duration + st.settle_s) / self.dt - 1e-9)
        n_release = max(1, math.ceil(st.release_s / self.dt - 1e-9))
        note = (f"lowered to the rest pose along a {move.duration:.2f} s move, held "
                f"{st.settle_s:g} s, released over {n_release * self.dt:g} s")
        done = 0
        try:
            try:
                for i in range(n_hold + n_release):
                    if i >= n_hold:
                        # The release: each channel's ceiling falls linearly from what it
                        # had to 0 while the controller holds the leg at rest.
                        if i == n_hold:
                            c0 = np.maximum(tally.u_sent, 0.0)
                        self.safety.set_ceiling(c0 * (1.0 - (i + 1 - n_hold) / n_release))
                    self._control_step(log, t0, k + i, "lower", tally, True)
                    done += 1
                    self._check_misses(tally, k + i)
            finally:
                self.safety.set_ceiling(None)
        except _StopError as stop:
            if stop.reason is StopReason.DEVICE_ERROR:
                return _End(EndPath.CUT, f"lowering cut by a device failure: {stop.message}",
                            lower_steps=done)
            note = (f"lowering abandoned after {done} steps ({stop.reason.value}: "
                    f"{stop.message.splitlines()[0]}); open-loop ramp")
            self._phase = "ramp"
            n = self._ramp(log, t0, k + done, tally)
            return _End(EndPath.RAMP, note, lower_steps=done, ramp_steps=n)
        except KeyboardInterrupt:
            self._phase = "ramp"
            n = self._ramp(log, t0, k + done, tally)
            return _End(EndPath.RAMP, "lowering cut short by Ctrl-C; open-loop ramp",
                        lower_steps=done, ramp_steps=n)
        self._phase = "ramp"
        n = self._ramp(log, t0, k + done, tally)
        return _End(EndPath.LOWERED, note, lower_steps=done, ramp_steps=n)

    def _ramp(self, log: SessionLogWriter, t0: float, k: int, tally: _Tally) -> int:
        """Ramp from the last command sent to zero on the schedule from step k; returns
        the samples sent. A device that fails or refuses during the ramp ends it at once."""
        n = 0
        u = tally.u_sent
        if not np.any(u > 0):
            return 0
        try:
            while True:
                deadline = t0 + (k + n) * self.dt
                self.clock.sleep_until(deadline)
                ts = (k + n) * self.dt
                errors = []
                try:
                    meas, truth = self.source.read(ts), self._truth()
                except Exception as exc:
                    meas, truth = None, None
                    errors.append(f"read: {exc!r}")
                u = self.safety.ramp_down(u)
                q = None if meas is None else np.asarray(meas.q, dtype=float)
                if q is not None and q.shape == (self.safety.nq,) and np.all(np.isfinite(q)):
                    u, _ = self.safety.rom_guard(q, u)  # groups pushing out of the RoM: 0
                cmd = self.safety.command(u, Status.FALLBACK_RAMP, None,
                                          message="runner stop: ramp to zero")
                try:
                    res = self.stimulator.send(cmd, ts)
                except DeviceError:
                    log.write(self._record(k + n, "ramp", meas, cmd, None, {}, False,
                                           tally.misses, truth))
                    return n + 1
                tally.u_sent = np.asarray(cmd.u, dtype=float).copy()
                try:
                    self.source.apply(cmd.u, ts)
                except Exception as exc:
                    errors.append(f"apply: {exc!r}")
                if meas is not None:
                    tally.end_speeds(meas.qd, truth)
                offset = self.clock.now() - deadline
                rec = self._record(k + n, "ramp", meas, cmd, res, {"sent_s": offset},
                                   False, tally.misses, truth)
                if errors:
                    rec["errors"] = errors
                    tally.ramp_errors.extend(f"k={k + n}: {e}" for e in errors)
                    _log.warning("ramp step %d: %s", k + n, "; ".join(errors))
                log.write(rec)
                n += 1
                if not np.any(u > 0):
                    return n
        except KeyboardInterrupt:  # Ctrl-C during the ramp: stop now (the caller stops)
            return n


@dataclass
class _Tally:
    """What the loop counts as it goes (one per session)."""

    u_sent: np.ndarray
    offsets: list[float] = field(default_factory=list)
    misses: int = 0
    run: int = 0
    longest: int = 0
    last_q: np.ndarray | None = None
    last_qd: np.ndarray | None = None
    peak_speed: float = 0.0
    peak_true_speed: float | None = None
    ramp_errors: list[str] = field(default_factory=list)

    def end_speeds(self, qd: Any, truth: dict[str, list[float]] | None) -> None:
        """Track the peak joint speeds (measured, and the simulated plant's true one)
        during the end of the session."""
        v = np.abs(np.asarray(qd, dtype=float))
        if v.size and np.all(np.isfinite(v)):
            self.peak_speed = max(self.peak_speed, float(np.max(v)))
        if truth is not None and truth.get("qd") is not None:
            vt = float(np.max(np.abs(np.asarray(truth["qd"], dtype=float))))
            self.peak_true_speed = max(self.peak_true_speed or 0.0, vt)


@dataclass(frozen=True)
class _End:
    path: EndPath
    note: str
    lower_steps: int = 0
    ramp_steps: int = 0


__all__ = ["LOWERING_STOPS", "EndPath", "Runner", "RunnerSettings", "SessionResult", "StartupError",
           "StopReason"]

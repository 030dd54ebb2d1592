"""The guardian: a small process that owns the stimulator and stops it when the runner dies.

Started (``emsmpc.devices.guardian.main`` in a new Python process) by
:class:`~emsmpc.devices.guarded.GuardedStimulator` (the runner's side), never by hand. The
runner's process may die in ways that run no ``finally`` (SIGKILL, an out-of-memory kill,
a segfault in a native library, a closed laptop lid); the guardian is a second process
that owns the serial port, so something is left to send Stop.

What it does
------------
- It reads requests from its standard input and answers on its standard output, one JSON
  object per line (:func:`encode`). The first request is ``hello`` with a
  :class:`GuardianSpec` (which backend, its port and timeouts, the DeviceProfile and the
  SafetyLimits as dicts) and the guardian log's path; it builds the backend then. The
  others are ``open``, ``configure``, ``send``, ``stop``, ``close`` and ``heartbeat``,
  each answered with ``{"ok": ..., "state": ..., "stop": ..., "sends": ..., "id": ...}``
  (the backend's state, its stop record, the sends it accepted, the request's id; an
  error adds ``"error": <class name>, "message": ...``). The client skips an answer
  whose id is not its request's (the answer to a wait that a Ctrl-C interrupted).
- Every ``send`` goes through the backend's own ``send``: the limits are checked again in
  this process, and the backend's state machine (stopped means stopped) holds here too.
  A request carries the moment its sender stops waiting (``expires_mono``,
  ``time.monotonic()``, one clock for every process of the machine); one handled later
  (the guardian was suspended) is refused and nothing is done, since the runner has
  given up on it. Stop and close never expire.
- **The runner is gone**: end of file on its standard input (the kernel closes the
  runner's end of the pipe when it dies, however it dies), a broken pipe when it
  answers, or a new parent process: it sends Stop, logs, closes and exits. The kernel
  frees a killed process's memory before it closes its files, so the end of file comes
  about 20 ms after a SIGKILL of a runner that imported emsmpc and 120-210 ms for one
  holding 1 GB; while stimulating the heartbeat below bounds it.
- **The runner hangs** (a stopped process, a deadlock, a swapped-out machine): while
  stimulating, no request for ``heartbeat_timeout_s`` (default 0.1 s, five periods at
  50 Hz; every ``send`` counts) and it sends Stop and logs; it stays up, stopped, so a
  runner that comes back gets a DeviceError on its next send ("stopped ... heartbeat
  missed"), and exits when the runner is gone.
- SIGTERM, SIGINT and SIGHUP stop the device, then it exits. It runs in a session of its
  own (``start_new_session``), so the terminal's Ctrl-C reaches the runner only, which
  ramps down through the guardian.
- Its log (JSON lines, one object per event, flushed at once): ``start``, every
  ``state`` change (from, to, why), ``heartbeat_missed`` and ``runner_gone`` with the
  silence before them, every ``stop`` it sent (reason, acknowledged or not, how long it
  took), ``error`` for every refused request, ``signal``, ``exit``. Each carries ``t``
  (time.time(), s), ``mono_s`` (time.monotonic(), s) and ``pid``.

The protocol's standard output is kept for answers only: at start the guardian moves it
to a private descriptor and points descriptor 1 at its standard error, so a stray print
from a library cannot corrupt the channel.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices.backend import DeviceState, StimulatorBase
from emsmpc.devices.base import DeviceConfigError, DeviceError, StimulatorConfig
from emsmpc.errors import ConfigError, parse_choice
from emsmpc.models.muscle import DeviceProfile

__all__ = [
    "PROTOCOL_VERSION",
    "GuardedBackend",
    "GuardianLog",
    "GuardianSpec",
    "LineReader",
    "encode",
    "main",
    "serve",
]

#: The request/answer protocol's version (``hello`` carries it; a mismatch is refused).
PROTOCOL_VERSION = 1


class GuardedBackend(str, Enum):
    """The backends a guardian can own."""

    REHASTIM2 = "rehastim2"
    SIMULATED = "simulated"


def _finite_positive(name: str, value: object, allowed: str = "a finite number > 0") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0):
        raise DeviceConfigError(f"guardian spec: {name} must be {allowed}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class GuardianSpec:
    """What the guardian builds and how it watches the runner (JSON-able:
    :meth:`to_dict`, :meth:`from_dict`).

    Attributes:
        backend: :class:`GuardedBackend` ("rehastim2", or "simulated" for tests).
        port: the serial device of a RehaStim2 (e.g. "/dev/ttyUSB0"; a pty path for the
            fake); required for "rehastim2", unused for "simulated".
        profile: the DeviceProfile every send is checked against (in both processes).
        limits: stricter device-unit limits, or None (the profile's maxima).
        ack_timeout_s: s, > 0, RehaStim2: how long to wait for each acknowledgement.
        init_timeout_s: s, > 0, RehaStim2: how long ``open`` waits for the device's Init.
        stall_timeout_s: s, > 0, or None, RehaStim2's stall guard (inside the guardian).
        latency_s: s, >= 0, the simulated stimulator's latency (slept).
        max_channels: the device's channels (1..max_channels), >= 1.
        heartbeat_timeout_s: s, > 0, while stimulating: no request for this long and the
            guardian stops the device.
    """

    backend: GuardedBackend = GuardedBackend.SIMULATED
    port: str | None = None
    profile: DeviceProfile = field(default_factory=DeviceProfile)
    limits: SafetyLimits | None = None
    ack_timeout_s: float = 0.1
    init_timeout_s: float = 2.0
    stall_timeout_s: float | None = 0.25
    latency_s: float = 0.0
    max_channels: int = 8
    heartbeat_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        backend = parse_choice(GuardedBackend, self.backend, "guardian spec: backend",
                               DeviceConfigError)
        object.__setattr__(self, "backend", backend)
        if backend is GuardedBackend.REHASTIM2 and not (isinstance(self.port, str)
                                                         and self.port):
            raise DeviceConfigError(f"guardian spec: port must name the serial device for "
                                    f"backend 'rehastim2', got {self.port!r}")
        if not isinstance(self.profile, DeviceProfile):
            raise DeviceConfigError(f"guardian spec: profile must be a DeviceProfile, got "
                                    f"{type(self.profile).__name__}")
        if self.limits is not None and not isinstance(self.limits, SafetyLimits):
            raise DeviceConfigError(f"guardian spec: limits must be SafetyLimits or None, got "
                                    f"{type(self.limits).__name__}")
        for name in ("ack_timeout_s", "init_timeout_s", "heartbeat_timeout_s"):
            object.__setattr__(self, name, _finite_positive(name, getattr(self, name)))
        if self.stall_timeout_s is not None:
            object.__setattr__(self, "stall_timeout_s", _finite_positive(
                "stall_timeout_s", self.stall_timeout_s, "a finite number > 0, or None"))
        lat = self.latency_s
        if isinstance(lat, bool) or not isinstance(lat, (int, float)) or not (
                math.isfinite(lat) and lat >= 0):
            raise DeviceConfigError(f"guardian spec: latency_s must be a finite number >= 0, "
                                    f"got {lat!r}")
        mc = self.max_channels
        if isinstance(mc, bool) or not isinstance(mc, int) or mc < 1:
            raise DeviceConfigError(f"guardian spec: max_channels must be an integer >= 1, "
                                    f"got {mc!r}")

    @property
    def device_name(self) -> str:
        """The backend's name in messages ("RehaStim2", "simulated stimulator")."""
        return "RehaStim2" if self.backend is GuardedBackend.REHASTIM2 else (
            "simulated stimulator")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (profile and limits as dicts of their fields)."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["backend"] = self.backend.value
        out["profile"] = dataclasses.asdict(self.profile)
        out["limits"] = None if self.limits is None else dataclasses.asdict(self.limits)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GuardianSpec:
        """The spec of :meth:`to_dict` (or one written by hand: missing fields take their
        defaults).

        Raises:
            DeviceConfigError: an unknown field, or a value outside what is allowed.
        """
        if not isinstance(data, Mapping):
            raise DeviceConfigError(f"guardian spec must be a mapping, got "
                                    f"{type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise DeviceConfigError(f"guardian spec: unknown fields {unknown}; allowed: "
                                    f"{sorted(known)}")
        kw = dict(data)
        for name, kind in (("profile", DeviceProfile), ("limits", SafetyLimits)):
            value = kw.get(name)
            if isinstance(value, Mapping):
                try:
                    kw[name] = kind(**value)
                except TypeError as exc:
                    raise DeviceConfigError(f"guardian spec: {name}: {exc}") from None
                except ConfigError as exc:
                    raise DeviceConfigError(f"guardian spec: {name}: {exc}") from None
        return cls(**kw)

    def build(self) -> StimulatorBase:
        """The backend itself (in the guardian's process)."""
        if self.backend is GuardedBackend.REHASTIM2:
            from emsmpc.devices.rehastim2 import RehaStim2

            return RehaStim2(str(self.port), profile=self.profile, limits=self.limits,
                             ack_timeout_s=self.ack_timeout_s,
                             init_timeout_s=self.init_timeout_s,
                             stall_timeout_s=self.stall_timeout_s)
        from emsmpc.devices.simulated import SimulatedStimulator

        return SimulatedStimulator(profile=self.profile, limits=self.limits,
                                   max_channels=self.max_channels, latency_s=self.latency_s,
                                   sleep=True, history=1000)


# ------------------------------------------------------------------ the wire


def encode(message: Mapping[str, Any]) -> bytes:
    """One message: compact JSON, then a newline (JSON escapes newlines inside strings)."""
    return json.dumps(message, separators=(",", ":"), allow_nan=True).encode() + b"\n"


def write_all(fd: int, data: bytes) -> None:
    """Write every byte (a pipe may take a long message in parts); OSError if gone."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


class LineReader:
    """Messages from a file descriptor, one JSON object per line, with a deadline.

    :meth:`next` returns ("line", message), ("timeout", None) or ("eof", None);
    a line that is not a JSON object is ("bad", None)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buffer = bytearray()
        self.eof = False

    def next(self, timeout_s: float | None) -> tuple[str, dict[str, Any] | None]:
        """The next message within ``timeout_s`` seconds (None: wait for ever)."""
        deadline = None if timeout_s is None else time.perf_counter() + timeout_s
        while True:
            end = self.buffer.find(b"\n")
            if end >= 0:
                line = bytes(self.buffer[:end])
                del self.buffer[: end + 1]
                try:
                    msg = json.loads(line)
                except ValueError:
                    return "bad", None
                return ("line", msg) if isinstance(msg, dict) else ("bad", None)
            if self.eof:
                return "eof", None
            wait = None if deadline is None else max(0.0, deadline - time.perf_counter())
            ready, _, _ = select.select([self.fd], [], [], wait)
            if not ready:
                return "timeout", None
            try:
                chunk = os.read(self.fd, 65536)
            except OSError:
                chunk = b""
            if not chunk:
                self.eof = True
            else:
                self.buffer += chunk


# ------------------------------------------------------------------ the log


class GuardianLog:
    """The guardian's JSON-lines log (module docstring); ``path`` None: nothing written.
    Thread-safe (a backend's stall guard changes the state from its own thread)."""

    def __init__(self, path: str | os.PathLike[str] | None) -> None:
        self.path = None if path is None else Path(path)
        self._lock = threading.Lock()
        self._file = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")

    def write(self, event: str, **fields: Any) -> None:
        rec = {"t": time.time(), "mono_s": time.monotonic(), "pid": os.getpid(),
               "event": event, **fields}
        if self._file is None:
            return
        line = json.dumps(rec, default=str)
        with self._lock:
            self._file.write(line + "\n")
            self._file.flush()

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


# ------------------------------------------------------------------ the program


class _SignalledError(Exception):
    """SIGTERM, SIGINT or SIGHUP arrived."""


def _state_reply(backend: StimulatorBase | None) -> dict[str, Any]:
    if backend is None:
        return {"state": DeviceState.CLOSED.value, "stop": None, "sends": 0}
    rec = backend.stop_record
    return {"state": backend.state.value, "stop": None if rec is None else rec.as_dict(),
            "sends": backend.sends}


def _error_reply(exc: BaseException, backend: StimulatorBase | None) -> dict[str, Any]:
    kind = ("DeviceConfigError" if isinstance(exc, (DeviceConfigError, ConfigError))
            else "DeviceError")
    message = str(exc) if isinstance(exc, (DeviceError, ConfigError)) else (
        f"guardian: internal error {type(exc).__name__}: {exc}")
    return {"ok": False, "error": kind, "message": message, **_state_reply(backend)}


def _floats(msg: Mapping[str, Any], key: str) -> np.ndarray:
    value = msg.get(key)
    return np.zeros(0) if value is None else np.asarray(value, dtype=float)


class _Guardian:
    """The request loop (module docstring)."""

    def __init__(self, rfd: int, wfd: int) -> None:
        self.reader = LineReader(rfd)
        self.wfd = wfd
        self.log = GuardianLog(None)
        self.backend: StimulatorBase | None = None
        self.spec: GuardianSpec | None = None
        self.parent = os.getppid()
        self.last = time.perf_counter()

    def reply(self, message: Mapping[str, Any]) -> bool:
        """Answer; False if the runner is gone (broken pipe)."""
        try:
            write_all(self.wfd, encode(message))
        except OSError:
            return False
        return True

    def stop(self, reason: str) -> None:
        """Stop the device and log the attempt."""
        backend = self.backend
        if backend is None or not backend.is_open:
            return
        t0 = time.perf_counter()
        backend.stop(reason)
        took = time.perf_counter() - t0
        rec = backend.last_stop_attempt
        self.log.write("stop", reason=reason, acknowledged=None if rec is None else
                       rec.acknowledged, error=None if rec is None else rec.error,
                       took_s=took)

    def hello(self) -> bool:
        status, msg = self.reader.next(None)
        if status != "line" or msg is None or msg.get("op") != "hello":
            return False
        try:
            if msg.get("version") != PROTOCOL_VERSION:
                raise DeviceConfigError(f"guardian: protocol version {msg.get('version')!r} "
                                        f"is not this guardian's {PROTOCOL_VERSION}")
            self.spec = GuardianSpec.from_dict(msg.get("spec") or {})
            self.log = GuardianLog(msg.get("log_path"))
            self.backend = self.spec.build()
        except Exception as exc:
            self.reply({**_error_reply(exc, None), "id": msg.get("id")})
            return False
        log = self.log
        self.backend.on_state = lambda old, new, why: log.write(
            "state", from_state=old.value, to_state=new.value, why=why)
        log.write("start", runner_pid=msg.get("runner_pid"), spec=self.spec.to_dict(),
                  protocol=PROTOCOL_VERSION, python=sys.version.split()[0])
        return self.reply({"ok": True, "pid": os.getpid(), "id": msg.get("id"),
                           **_state_reply(self.backend)})

    def handle(self, msg: Mapping[str, Any]) -> dict[str, Any]:
        backend = self.backend
        assert backend is not None
        op = msg.get("op")
        result: dict[str, Any] | None = None
        expires = msg.get("expires_mono")
        late = time.monotonic() - expires if isinstance(expires, (int, float)) else 0.0
        if late > 0:
            raise DeviceError(f"guardian: {op}: the request expired {late:.3f} s ago (the "
                              f"runner gave up waiting); nothing done")
        if op == "open":
            backend.open()
        elif op == "configure":
            c = msg.get("config") or {}
            try:
                config = StimulatorConfig(groups=tuple(c["groups"]),
                                          channels=tuple(int(v) for v in c["channels"]),
                                          frequency_hz=float(c["frequency_hz"]),
                                          mode=str(c.get("mode", "current")))
            except (KeyError, TypeError, ValueError) as exc:
                raise DeviceConfigError(f"guardian: configure: a config needs groups, "
                                        f"channels, frequency_hz and mode ({exc!r})") from None
            backend.configure(config)
        elif op == "send":
            try:
                command = Command(u=_floats(msg, "u"), current_ma=_floats(msg, "current_ma"),
                                  pulse_width_us=_floats(msg, "pulse_width_us"),
                                  charge_uc=_floats(msg, "charge_uc"))
                t = float(msg["t"])
            except (KeyError, TypeError, ValueError) as exc:
                raise DeviceError(f"{backend.name}: refused: a send needs t and u as numbers "
                                  f"({exc!r}); nothing sent") from None
            res = backend.send(command, t)
            result = {"t": res.t, "current_ma": list(res.current_ma),
                      "pulse_width_us": list(res.pulse_width_us), "latency_s": res.latency_s,
                      "acknowledged": res.acknowledged, "notes": list(res.notes)}
        elif op == "stop":
            reason = msg.get("reason")
            t = msg.get("t")
            if backend.is_open:
                backend.stop(f"runner: {reason}" if reason else "runner: stop()",
                             None if t is None else float(t))
                rec = backend.last_stop_attempt
                self.log.write("stop", reason=reason, acknowledged=None if rec is None else
                               rec.acknowledged, error=None if rec is None else rec.error,
                               by="runner")
        elif op == "close":
            backend.close()
        elif op != "heartbeat":
            raise DeviceError(f"guardian: unknown request op={op!r}; allowed: open, "
                              f"configure, send, stop, close, heartbeat")
        out: dict[str, Any] = {"ok": True, **_state_reply(backend)}
        if result is not None:
            out["result"] = result
        return out

    def watch_timeout(self) -> float:
        """How long to wait for the next request: until the heartbeat is due while
        stimulating, else a slow poll of the parent process."""
        backend, spec = self.backend, self.spec
        assert backend is not None and spec is not None
        if backend.state is DeviceState.STIMULATING:
            return max(0.0, self.last + spec.heartbeat_timeout_s - time.perf_counter())
        return 0.5

    def loop(self) -> str:
        """Serve until the runner is gone or closed; returns why it ended."""
        backend, spec = self.backend, self.spec
        assert backend is not None and spec is not None
        while True:
            status, msg = self.reader.next(self.watch_timeout())
            now = time.perf_counter()
            silence = now - self.last
            if status == "timeout":
                if os.getppid() != self.parent:
                    self.log.write("runner_gone", how="new parent process", silence_s=silence)
                    return "runner_gone"
                if (backend.state is DeviceState.STIMULATING
                        and silence >= spec.heartbeat_timeout_s):
                    self.log.write("heartbeat_missed", silence_s=silence,
                                   heartbeat_timeout_s=spec.heartbeat_timeout_s)
                    self.stop(f"guardian: heartbeat missed: no request from the runner for "
                              f"{silence * 1e3:.0f} ms (heartbeat_timeout_s="
                              f"{spec.heartbeat_timeout_s:g})")
                continue
            if status == "eof":
                self.log.write("runner_gone", how="end of file", silence_s=silence)
                return "runner_gone"
            self.last = now
            if status == "bad" or msg is None:
                answer = _error_reply(DeviceError("guardian: a request that is not a JSON "
                                                  "object; nothing done"), backend)
            else:
                try:
                    answer = self.handle(msg)
                except Exception as exc:
                    if not isinstance(exc, (DeviceError, ConfigError)):
                        self.stop(f"guardian: internal error {type(exc).__name__}: {exc}")
                    answer = _error_reply(exc, backend)
                    self.log.write("error", op=msg.get("op"), message=answer["message"])
            if msg is not None and "id" in msg:
                answer["id"] = msg["id"]
            if not self.reply(answer):
                self.log.write("runner_gone", how="broken pipe", silence_s=0.0)
                return "runner_gone"
            if msg is not None and msg.get("op") == "close":
                return "closed"

    def run(self) -> int:
        code = 0
        why = "closed"
        try:
            if not self.hello():
                return 2
            why = self.loop()
        except _SignalledError as sig:
            why = str(sig)
            self.log.write("signal", name=why)
        except BaseException as exc:  # stop whatever happened, then report
            why = f"{type(exc).__name__}: {exc}"
            self.log.write("error", op=None, message=f"guardian: {why}")
            code = 1
        finally:
            _quiet_signals()  # the Stop below must not be interrupted by a second signal
            backend = self.backend
            if backend is not None and backend.is_open:
                try:
                    self.stop(f"guardian: {why}" if why != "runner_gone"
                              else "guardian: the runner is gone")
                    backend.close()
                except BaseException as exc:  # the device's watchdog backs it
                    self.log.write("error", op="close", message=repr(exc))
            self.log.write("exit", why=why, code=code)
            self.log.close()
        return code


def _quiet_signals() -> None:
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)


def serve(rfd: int, wfd: int) -> int:
    """Run the guardian on these descriptors (requests in, answers out); its exit code."""
    return _Guardian(rfd, wfd).run()


def main() -> int:
    """The guardian program (``python -c "from emsmpc.devices.guardian import main; main()"``,
    as GuardedStimulator starts it): serve on standard input and output; its exit code."""

    def on_signal(signum: int, frame: object) -> None:
        raise _SignalledError(signal.Signals(signum).name)

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)
    rfd, wfd = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(2, 1)  # a stray print goes to standard error, never into the answers
    sys.stdout = sys.stderr
    return serve(rfd, wfd)


if __name__ == "__main__":
    sys.exit(main())

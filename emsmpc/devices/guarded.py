"""GuardedStimulator: the runner's side of the guardian (:mod:`emsmpc.devices.guardian`).

It is a :class:`~emsmpc.devices.backend.StimulatorBase`, so the state machine (stopped
means stopped) and the per-send limit check run in the runner's process as in any
backend; then it forwards each call to the guardian process, which owns the real
backend and checks everything again in its own process::

    from emsmpc.devices import GuardedStimulator, GuardianSpec

    spec = GuardianSpec(backend="rehastim2", port="/dev/ttyUSB0", profile=profile)
    with GuardedStimulator(spec, log_path="session.guardian.jsonl") as stim:
        stim.configure(config)
        stim.send(command, t)        # every 20 ms: each send is also the heartbeat

- :meth:`~GuardedStimulator.open` starts the guardian (a new Python process in a session
  of its own, ``close_fds``: the terminal's Ctrl-C reaches the runner only), hands it the
  spec and opens the device through it. Starting takes about as long as importing
  emsmpc (1.2-1.5 s measured); the device's Init handshake follows.
- Each request waits at most ``reply_timeout_s`` (``open``: the device's
  ``init_timeout_s`` more). A guardian that exits, breaks the pipe or does not answer in
  time is a DeviceError, and the link is given up: the runner closes its end of the
  pipe, so a guardian that is merely slow sees the end of file and stops the device.
  Later calls fail at once ("the guardian is gone"; nothing sent).
- A send's ``latency_s`` is the whole round trip (runner -> guardian -> device ack ->
  runner); :attr:`~GuardedStimulator.device_latency_s` is the device's part.
- :meth:`~GuardedStimulator.heartbeat` tells the guardian the runner is alive in a phase
  without sends and returns the guardian's state; if the guardian stopped the device on
  its own (a missed heartbeat), this side turns STOPPED too.
- :meth:`~GuardedStimulator.close` closes the device through the guardian, which then
  exits; one that has not exited after ``exit_timeout_s`` is killed.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.devices.backend import DeviceState, StimulatorBase
from emsmpc.devices.base import DeviceConfigError, DeviceError, SendResult, StimulatorConfig
from emsmpc.devices.guardian import (
    PROTOCOL_VERSION,
    GuardedBackend,
    GuardianSpec,
    LineReader,
    encode,
    write_all,
)

__all__ = ["GUARDIAN_COMMAND", "GuardedStimulator"]

#: The guardian program, as ``python -c`` runs it.
GUARDIAN_COMMAND = "import sys; from emsmpc.devices.guardian import main; sys.exit(main())"


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            0 < value < float("inf")):
        raise DeviceConfigError(f"GuardedStimulator: {name} must be a finite number > 0, got "
                                f"{value!r}")
    return float(value)


class GuardedStimulator(StimulatorBase):
    """A stimulator whose device is owned by a guardian process (module docstring).

    Args:
        spec: the :class:`~emsmpc.devices.guardian.GuardianSpec`, or its dict.
        log_path: the guardian's JSON-lines log; None: none is written.
        reply_timeout_s: s, > 0, the longest wait for one answer (open: plus the
            device's init_timeout_s).
        start_timeout_s: s, > 0, the longest wait for a new guardian to answer ``hello``
            (it imports emsmpc first).
        exit_timeout_s: s, > 0, how long :meth:`close` waits for the guardian to exit
            before killing it.
        python: the interpreter that runs the guardian; default ``sys.executable``.

    Attributes:
        spec: the GuardianSpec.
        process: the guardian's ``subprocess.Popen`` while it runs, else None.
        guardian_state: the guardian backend's DeviceState in its last answer.
        guardian_stop: the guardian's stop record (a dict) in its last answer, or None.
        guardian_sends: the sends the guardian's backend accepted, in its last answer.
        device_latency_s: s, the device's part of the last send's latency.
    """

    def __init__(
        self,
        spec: GuardianSpec | Mapping[str, Any],
        log_path: str | os.PathLike[str] | None = None,
        reply_timeout_s: float = 1.0,
        start_timeout_s: float = 60.0,
        exit_timeout_s: float = 2.0,
        python: str | None = None,
    ) -> None:
        spec = spec if isinstance(spec, GuardianSpec) else GuardianSpec.from_dict(spec)
        spec.build()  # the backend's own checks (a profile above the device...) now, not at open
        super().__init__(spec.profile, spec.limits, spec.max_channels)
        self.spec = spec
        self.name = f"{spec.device_name} (guarded)"
        self.log_path = None if log_path is None else Path(log_path)
        self.reply_timeout_s = _positive("reply_timeout_s", reply_timeout_s)
        self.start_timeout_s = _positive("start_timeout_s", start_timeout_s)
        self.exit_timeout_s = _positive("exit_timeout_s", exit_timeout_s)
        self.python = python or sys.executable
        self.process: subprocess.Popen[bytes] | None = None
        self.guardian_state: DeviceState | None = None
        self.guardian_stop: dict[str, Any] | None = None
        self.guardian_sends = 0
        self.device_latency_s = 0.0
        self._io = threading.RLock()
        self._reader: LineReader | None = None
        self._broken: str | None = None
        self._serial = 0  # the id of the last request; its answer echoes it

    # ------------------------------------------------------------------ the link

    def _start(self) -> None:
        root = str(Path(__file__).resolve().parents[2])  # the folder that holds emsmpc/
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        try:
            proc = subprocess.Popen(
                [self.python, "-c", GUARDIAN_COMMAND], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, bufsize=0, close_fds=True, start_new_session=True,
                env=env)
        except OSError as exc:
            raise DeviceError(f"{self.name}: cannot start the guardian ({self.python}): "
                              f"{exc}") from None
        assert proc.stdin is not None and proc.stdout is not None
        self.process = proc
        self._reader = LineReader(proc.stdout.fileno())
        self._broken = None
        hello = {"op": "hello", "version": PROTOCOL_VERSION, "spec": self.spec.to_dict(),
                 "log_path": None if self.log_path is None else str(self.log_path),
                 "runner_pid": os.getpid()}
        self._call(hello, self.start_timeout_s)

    def _give_up(self, why: str) -> None:
        """Mark the link broken and close our end of the requests, so a guardian that is
        alive sees the end of file and stops the device."""
        self._broken = why
        proc = self.process
        if proc is not None and proc.stdin is not None:
            try:
                proc.stdin.close()
            except OSError:
                pass

    def _call(self, message: Mapping[str, Any], timeout_s: float) -> dict[str, Any]:
        """Send one request and wait for its answer; DeviceError for a refusal, a guardian
        that is gone, or no answer in time."""
        op = message.get("op")
        with self._io:
            self._serial += 1
            serial = self._serial
            message = {**message, "id": serial}
            if op not in ("stop", "close"):  # a late Stop still stops: it never expires
                message["expires_mono"] = time.monotonic() + timeout_s
            proc, reader = self.process, self._reader
            if self._broken is not None or proc is None or reader is None:
                why = self._broken or "not started"
                raise DeviceError(f"{self.name}: {op}: the guardian is gone ({why}); "
                                  f"nothing sent")
            assert proc.stdin is not None
            try:
                write_all(proc.stdin.fileno(), encode(message))
            except (OSError, ValueError) as exc:
                self._give_up(f"cannot write to it: {exc}")
                raise DeviceError(f"{self.name}: {op}: the guardian is gone ({exc}); "
                                  f"nothing sent") from None
            deadline = time.perf_counter() + timeout_s
            while True:  # skip the answers to requests whose wait was interrupted
                status, answer = reader.next(max(0.0, deadline - time.perf_counter()))
                if status != "line" or answer is None or answer.get("id") == serial:
                    break
            if status == "timeout":
                self._give_up(f"no answer within {timeout_s * 1e3:.0f} ms to {op}")
                raise DeviceError(f"{self.name}: {op}: the guardian did not answer within "
                                  f"{timeout_s * 1e3:.0f} ms; the link is given up")
            if status != "line" or answer is None:
                code = proc.poll()
                if code is None:
                    try:
                        code = proc.wait(timeout=0.2)
                    except subprocess.TimeoutExpired:
                        code = None
                what = "sent a bad answer" if status == "bad" else (
                    f"exited (code {code})" if code is not None else "closed its answers")
                self._give_up(what)
                raise DeviceError(f"{self.name}: {op}: the guardian {what}")
        self.guardian_state = DeviceState(answer.get("state", "closed"))
        self.guardian_stop = answer.get("stop")
        self.guardian_sends = int(answer.get("sends", 0))
        if not answer.get("ok"):
            kind = DeviceConfigError if answer.get("error") == "DeviceConfigError" else (
                DeviceError)
            raise kind(str(answer.get("message")))
        return answer

    def _shutdown(self) -> None:
        """Close the pipes and wait for the guardian to exit (kill it after
        exit_timeout_s)."""
        proc = self.process
        if proc is None:
            return
        self._give_up(self._broken or "closed")
        try:
            proc.wait(timeout=self.exit_timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        self.process = None
        self._reader = None

    # ------------------------------------------------------------------ public

    def heartbeat(self) -> DeviceState:
        """Tell the guardian the runner is alive (a phase without sends); the guardian's
        state. If the guardian stopped the device on its own, this side turns STOPPED.

        Raises:
            DeviceError: the guardian is gone or did not answer.
        """
        answer = self._call({"op": "heartbeat"}, self.reply_timeout_s)
        state = DeviceState(answer["state"])
        if state is DeviceState.STOPPED and self.state in (DeviceState.CONFIGURED,
                                                           DeviceState.STIMULATING):
            why = (self.guardian_stop or {}).get("reason", "stopped")
            self.stop(f"the guardian stopped the device ({why})")
        return state

    @property
    def guardian_pid(self) -> int | None:
        """The guardian's process id while it runs."""
        return None if self.process is None else self.process.pid

    # ------------------------------------------------------------------ hooks

    def _open(self) -> None:
        extra = self.spec.init_timeout_s if self.spec.backend is GuardedBackend.REHASTIM2 else 0
        try:
            self._start()
            self._call({"op": "open"}, self.reply_timeout_s + extra)
        except BaseException:
            self._shutdown()
            raise

    def _configure(self, config: StimulatorConfig) -> None:
        self._call({"op": "configure", "config": dataclasses.asdict(config)},
                   self.reply_timeout_s)

    def _send_command(self, command: Command, current_ma: np.ndarray,
                      pulse_width_us: np.ndarray, t: float) -> SendResult:
        def listed(name: str) -> list[float]:
            value = getattr(command, name, None)
            return [] if value is None else [float(v) for v in np.ravel(value)]

        message = {"op": "send", "t": float(t), "u": listed("u"),
                   "current_ma": listed("current_ma"),
                   "pulse_width_us": listed("pulse_width_us"),
                   "charge_uc": listed("charge_uc")}
        t0 = time.perf_counter()
        answer = self._call(message, self.reply_timeout_s)
        round_trip = time.perf_counter() - t0
        r = answer["result"]
        self.device_latency_s = float(r["latency_s"])
        return SendResult(t=float(r["t"]), current_ma=tuple(r["current_ma"]),
                          pulse_width_us=tuple(r["pulse_width_us"]), latency_s=round_trip,
                          acknowledged=bool(r["acknowledged"]), notes=tuple(r["notes"]))

    def _send(self, current_ma: np.ndarray, pulse_width_us: np.ndarray, t: float) -> SendResult:
        raise DeviceError(f"{self.name}: internal: sends go through _send_command (the "
                          f"guardian needs u); nothing sent")

    def _stop(self) -> None:
        rec = self._last_attempt
        self._call({"op": "stop", "reason": None if rec is None else rec.reason,
                    "t": None if rec is None else rec.t}, self.reply_timeout_s)

    def _close(self) -> None:
        try:
            if self._broken is None and self.process is not None:
                self._call({"op": "close"}, self.reply_timeout_s)
        except DeviceError:
            pass
        finally:
            self._shutdown()

"""Sensor sources for the runner: where each step's measurement of q and qd comes from.

Every source has the same small interface (:class:`Source`)::

    m = source.read(t)       # Measurement (session time stamps) or None: nothing yet
    source.age(t)            # s since the newest fresh reading (inf: none yet)
    source.apply(u, t)       # the stimulation that was actually sent at t (the plant
                             # source integrates it; the others ignore it)
    source.finished          # True when a recording has run out
    source.close()

Times are *session* time, s: 0 at the runner's first deadline. A reading is *fresh*
when it is new since the previous ``read``; the runner stops the session (ramping the
stimulation to zero) when the newest fresh reading is older than its ``max_sensor_age_s``.

- :class:`SimulatedPlantSource`: the problem's closed-loop test plant
  (:meth:`emsmpc.sim.plant.Plant.from_problem`, with the settings' mismatch and sensor
  noise) stepped in time with the runner, driven by what the stimulator sent
  (hardware in the loop, without the hardware).
- :class:`ReplaySource`: recorded arrays (t, q, qd), e.g. the ``t_s``, ``q_meas``,
  ``qd_meas`` of an ``emsmpc simulate`` trace.npz (the CLI reads the file), played back
  on the session clock with a zero-order hold.
- :class:`UdpSource`: datagrams on a UDP port in the format of :func:`pack_udp`
  (docs/runtime.md), e.g. from an IMU pipeline such as OpenSenseRT that streams over the
  network; non-blocking, the newest datagram wins.
"""

from __future__ import annotations

import math
import socket
import struct
from typing import Protocol, runtime_checkable

import numpy as np

from emsmpc.errors import ConfigError
from emsmpc.ocp.problems import Problem
from emsmpc.sensing.measurement import Measurement
from emsmpc.sim.plant import Plant
from emsmpc.sim.scenario import ClosedLoopSettings


@runtime_checkable
class Source(Protocol):
    """A sensor source (module docstring)."""

    name: str
    finished: bool

    def read(self, t: float) -> Measurement | None:
        """The newest reading at session time t (s), or None if there is none yet."""
        ...

    def age(self, t: float) -> float:
        """s, t minus the time stamp of the newest fresh reading (inf if none)."""
        ...

    def apply(self, u: np.ndarray, t: float) -> None:
        """The stimulation u (nu,) in [0, 1] sent at session time t (s)."""
        ...

    def close(self) -> None: ...


class _Base:
    """Shared bookkeeping: the newest reading, its time stamp, freshness."""

    name = "source"

    def __init__(self) -> None:
        self.finished = False
        self._last: Measurement | None = None
        self._last_fresh_t = -math.inf
        self.fresh = False

    def age(self, t: float) -> float:
        return float(t) - self._last_fresh_t

    def apply(self, u: np.ndarray, t: float) -> None:
        return None

    def close(self) -> None:
        return None

    def _got(self, m: Measurement) -> Measurement:
        self._last, self._last_fresh_t, self.fresh = m, float(m.t), True
        return m


class SimulatedPlantSource(_Base):
    """The problem's closed-loop test plant, stepped one sample per :meth:`apply`.

    Args:
        problem: its plant is ``Plant.from_problem(problem, settings, seed=seed)``.
        settings: mismatch (strength, recruitment, fatigue), sensor noise, delay.
        seed: of the sensor noise.
        plant: a ready plant instead (reset to problem.x0).

    :meth:`read` (at t) gives the plant's sensor reading of its state at its own time,
    the sum of the samples applied so far (k dt); :meth:`apply` (u, t) holds u for one
    sample dt and integrates. :meth:`truth` gives the true (q, qd, a) for the log.
    """

    name = "sim"

    def __init__(self, problem: Problem, settings: ClosedLoopSettings | None = None, *,
                 seed: int = 0, plant: Plant | None = None) -> None:
        super().__init__()
        self.plant = plant or Plant.from_problem(problem, settings, seed=seed)
        self.plant.reset(problem.x0)
        self.dt = problem.dt
        self._measured_at = -math.inf

    def read(self, t: float) -> Measurement | None:
        if self.plant.t == self._measured_at:
            self.fresh = False
            return self._last
        self._measured_at = self.plant.t
        return self._got(self.plant.measure())

    def apply(self, u: np.ndarray, t: float) -> None:
        self.plant.step(np.asarray(u, dtype=float))

    def truth(self) -> dict[str, list[float]]:
        """The plant's true q (rad), qd (rad/s), a (1) now."""
        sl = self.plant.model.slices()
        x = self.plant.x
        return {"q": x[sl["q"]].tolist(), "qd": x[sl["qd"]].tolist(), "a": x[sl["a"]].tolist()}


class ReplaySource(_Base):
    """Recorded readings played back on the session clock (zero-order hold).

    Args:
        t: (K,) s, increasing time stamps of the recording (shifted so the first is 0).
        q, qd: (K, nq) rad and rad/s.
        name: label for the log.

    ``read(t)`` gives the last recorded reading at or before t, stamped with its recorded
    time; it is fresh when it is a new one. After the last one, :attr:`finished` is True.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray, name: str = "replay"
                 ) -> None:
        super().__init__()
        t = np.asarray(t, dtype=float).ravel()
        q = np.atleast_2d(np.asarray(q, dtype=float))
        qd = np.atleast_2d(np.asarray(qd, dtype=float))
        if t.size == 0 or q.shape != (t.size, q.shape[1]) or qd.shape != q.shape:
            raise ConfigError(f"replay needs t (K,), q and qd (K, nq) with the same K, got "
                              f"{t.shape}, {q.shape}, {qd.shape}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ConfigError("replay time stamps must be finite and strictly increasing")
        self.t, self.q, self.qd = t - t[0], q, qd
        self.name = name
        self._i = -1

    def read(self, t: float) -> Measurement | None:
        i = int(np.searchsorted(self.t, float(t) + 1e-9, side="right")) - 1
        if i < 0:
            self.fresh = False
            return None
        if i == self._i:
            self.fresh = False
            self.finished = i == self.t.size - 1
            return self._last
        self._i = i
        return self._got(Measurement(float(self.t[i]), self.q[i].copy(), self.qd[i].copy()))


#: The UDP datagram (little endian): magic, format version, nq, sequence number,
#: sender time stamp (s), then q (nq float64, rad) and qd (nq float64, rad/s).
UDP_MAGIC = b"EMSQ"
UDP_VERSION = 1
_HEAD = struct.Struct("<4sBBId")


def pack_udp(seq: int, t: float, q: np.ndarray, qd: np.ndarray) -> bytes:
    """One datagram of the UDP format (docs/runtime.md): 18 + 16 nq bytes."""
    q = np.asarray(q, dtype="<f8").ravel()
    qd = np.asarray(qd, dtype="<f8").ravel()
    if q.shape != qd.shape or not 0 < q.size < 256:
        raise ConfigError(f"q and qd must have the same 1..255 entries, got {q.shape}, {qd.shape}")
    return _HEAD.pack(UDP_MAGIC, UDP_VERSION, q.size, seq & 0xFFFFFFFF, float(t)) + \
        q.tobytes() + qd.tobytes()


def unpack_udp(data: bytes) -> tuple[int, float, np.ndarray, np.ndarray]:
    """(seq, sender t s, q (nq,), qd (nq,)) of one datagram; ConfigError if malformed."""
    if len(data) < _HEAD.size:
        raise ConfigError(f"UDP datagram of {len(data)} bytes is shorter than its header")
    magic, version, nq, seq, t = _HEAD.unpack_from(data)
    if magic != UDP_MAGIC or version != UDP_VERSION:
        raise ConfigError(f"UDP datagram has magic {magic!r} version {version}, expected "
                          f"{UDP_MAGIC!r} version {UDP_VERSION}")
    if len(data) != _HEAD.size + 16 * nq:
        raise ConfigError(f"UDP datagram for nq={nq} must be {_HEAD.size + 16 * nq} bytes, "
                          f"got {len(data)}")
    body = np.frombuffer(data, dtype="<f8", offset=_HEAD.size)
    return seq, float(t), body[:nq].astype(float), body[nq:].astype(float)


class UdpSource(_Base):
    """Readings from UDP datagrams (:func:`pack_udp`) on ``host:port``.

    Args:
        port: UDP port (0: any free one, see :attr:`port`).
        nq: the number of joints expected.
        host: interface to bind, default the loopback interface.

    ``read(t)`` drains every waiting datagram without blocking and keeps the one with
    the highest sequence number (older, reordered ones are dropped; a sender restart
    that begins again at 0 is taken after 1 s without a newer one). Senders' clocks are
    not the session's: the reading is stamped with its arrival, the session time of the
    ``read`` that found it; :attr:`sender_t` keeps the sender's stamp. Malformed
    datagrams are counted in :attr:`rejected` and ignored.
    """

    name = "udp"

    def __init__(self, port: int, nq: int, host: str = "127.0.0.1") -> None:
        super().__init__()
        self.nq = int(nq)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"cannot listen on UDP {host}:{port}: {exc}") from None
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.seq = -1
        self.sender_t = math.nan
        self.rejected = 0

    def read(self, t: float) -> Measurement | None:
        newest = None
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            try:
                seq, ts, q, qd = unpack_udp(data)
            except ConfigError:
                self.rejected += 1
                continue
            if q.size != self.nq:
                self.rejected += 1
                continue
            # A sender that restarted counts from 0 again: taken when it is the first
            # datagram of this read and nothing newer came for a second.
            restarted = (newest is None and self._last is not None and seq < self.seq
                         and self.age(t) > 1.0)
            if seq > self.seq or restarted:
                self.seq, newest = seq, (ts, q, qd)
        if newest is None:
            self.fresh = False
            return self._last
        self.sender_t = newest[0]
        return self._got(Measurement(float(t), newest[1], newest[2]))

    def close(self) -> None:
        self.sock.close()


__all__ = ["UDP_MAGIC", "UDP_VERSION", "ReplaySource", "SimulatedPlantSource", "Source",
           "UdpSource", "pack_udp", "unpack_udp"]

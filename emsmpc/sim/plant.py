"""The simulated leg a controller drives: variable-step integration, mismatch, delay.

:class:`Plant` integrates a :class:`~emsmpc.models.leg.LegModel` ODE between samples
with CasADi's CVODES (BDF, variable step and order; the light foot makes the full leg
stiff), reporting the state on a fine output grid (1 ms by default). The intensity is
held over each output interval, so a stimulation-to-activation delay is a shift of the
command by whole output intervals (the delay is rounded to the grid), and so is the
controller's compute latency (:meth:`Plant.step`'s ``latency_s``): a command reaches
the muscles that long after its sample starts. Each run of
constant intensity is one CVODES call over its output grid: CVODES fails its error test
when a piecewise-constant input jumps inside one multi-point call (casadi #3189,
reproduced with casadi 3.8.2), and restarting at the jump is what a variable-step
method wants anyway.

What a plant may differ in from the controller's model, without rebuilding anything:
the parameter vector ``p`` (strength per group, disturbance torques), its own
recruitment curve (Veltink's piecewise-linear one by default), fatigue states, and the
delay. ``Plant.from_problem`` makes the plant of a problem's closed-loop test
(:mod:`emsmpc.sim.scenario`).

The plant refuses nothing silently: an intensity outside [0, 1] or NaN, a NaN state,
or a failed integration raises :class:`~emsmpc.errors.PlantError`. Clamping is the
safety layer's job upstream; here a violation means a bug.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.errors import ConfigError, PlantError
from emsmpc.models.leg import LegModel
from emsmpc.ocp.problems import Problem
from emsmpc.sim.imu_sensors import ImuMeasurement
from emsmpc.sim.scenario import ClosedLoopSettings, NoiseCase, noise_case
from emsmpc.sim.sensors import JointSensor, Measurement


@dataclass(frozen=True)
class PlantStep:
    """The fine-grid trajectory of one sample: t (m,) s, x (m, nx), u_applied (m, nu).

    Row i is the state at t[i], the end of the i-th output interval, during which
    u_applied[i] was applied.
    """

    t: np.ndarray
    x: np.ndarray
    u_applied: np.ndarray


class Plant:
    """A leg driven by stimulation, integrated with CVODES.

    Args:
        model: the plant's model (its own recruitment and fatigue states).
        p: (model.np_,) the plant's parameters (mismatch); default nominal.
        dt: s, sample time: one :meth:`step` advances this much.
        output_dt: s, output grid (dt must be a whole multiple).
        delay_s: s, stimulation-to-activation delay (rounded to output_dt).
        sensor: the sensor :meth:`measure` uses; default noise-free.
        rtol, atol: CVODES tolerances.
    """

    def __init__(
        self,
        model: LegModel,
        p: np.ndarray | None = None,
        *,
        dt: float = 0.02,
        output_dt: float = 1e-3,
        delay_s: float = 0.0,
        sensor: JointSensor | ImuMeasurement | None = None,
        rtol: float = 1e-8,
        atol: float = 1e-10,
    ) -> None:
        self.model = model
        self.p = np.array(model.p_nominal if p is None else p, dtype=float).ravel()
        if self.p.shape != (model.np_,) or not np.all(np.isfinite(self.p)):
            raise ConfigError(
                f"plant parameters must be {model.np_} finite numbers ({model.p_names}), "
                f"got {p!r}"
            )
        if not (dt > 0 and output_dt > 0):
            raise ConfigError(f"dt and output_dt must be > 0 s, got {dt!r}, {output_dt!r}")
        n_sub = dt / output_dt
        if abs(n_sub - round(n_sub)) > 1e-9 * n_sub:
            raise ConfigError(
                f"dt = {dt} s must be a whole multiple of output_dt = {output_dt} s"
            )
        if not delay_s >= 0:
            raise ConfigError(f"delay_s must be >= 0 s, got {delay_s!r}")
        self.dt, self.output_dt, self.n_sub = float(dt), float(output_dt), round(n_sub)
        self.delay_steps = round(delay_s / output_dt)
        self.sensor = sensor
        x, u, p_sym = (ca.SX.sym(s, n) for s, n in (("x", model.nx), ("u", model.nu),
                                                     ("p", model.np_)))
        self._dae = {"x": x, "p": ca.vertcat(u, p_sym), "ode": model.ode(x, u, p_sym)}
        self._tolerances = {"abstol": atol, "reltol": rtol, "max_num_steps": 100000}
        self._integrators: dict[int, ca.Function] = {}
        self.reset(model.state())

    def _integrator(self, steps: int) -> ca.Function:
        """CVODES over ``steps`` output intervals at constant input (built once per length)."""
        if steps not in self._integrators:
            grid = [self.output_dt * (i + 1) for i in range(steps)]
            self._integrators[steps] = ca.integrator(
                f"plant_{steps}", "cvodes", self._dae, 0.0, grid, self._tolerances
            )
        return self._integrators[steps]

    @classmethod
    def from_problem(
        cls,
        problem: Problem,
        settings: ClosedLoopSettings | None = None,
        *,
        noise: NoiseCase | str | None = None,
        seed: int = 0,
        fatigue: bool | None = None,
        strength_scale: float | None = None,
        recruitment: str | None = None,
    ) -> Plant:
        """The closed-loop test plant of a problem: the same description with the
        mismatch of ``settings`` (default :class:`ClosedLoopSettings`: strength x 0.8,
        fatigue states in the plant whether or not the model has them, piecewise
        recruitment) and its noise case's sensor and delay. Keywords override the
        settings."""
        loop = settings or ClosedLoopSettings()
        case = loop.noise if noise is None else noise_case(noise)
        fat = loop.plant_fatigue if fatigue is None else fatigue
        model = problem.model.variant(recruitment=recruitment or loop.plant_recruitment,
                                      fatigue=fat)
        scale = loop.plant_strength_scale if strength_scale is None else strength_scale
        plant = cls(
            model,
            model.parameters(strength_scale=scale),
            dt=problem.dt,
            output_dt=loop.plant_output_dt,
            delay_s=case.delay_s if loop.plant_delay_s is None else loop.plant_delay_s,
            sensor=(ImuMeasurement(model, loop.imu, case, seed) if loop.sensing == "imu"
                    else JointSensor(case, model.nq, seed)),
        )
        plant.reset(problem.x0)
        return plant

    # -- state -------------------------------------------------------------------------

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Start from x0: the plant's own state (nx), or a state of a model without
        fatigue (fitness then starts at 1). Pending delayed commands are zero."""
        x0 = np.asarray(x0, dtype=float).ravel()
        m = self.model
        if m.fatigue and x0.shape == (m.nx - m.n_stim,):
            x0 = np.concatenate([x0, np.ones(m.n_stim)])
        if x0.shape != (m.nx,):
            raise PlantError(f"plant state must have {m.nx} entries ({m.x_names}), got {x0.shape}")
        self._check_state(x0, "initial state")
        self.x = x0.copy()
        self.t = float(t0)
        start = getattr(self.sensor, "start", None)
        if start is not None:  # IMUs calibrate on a static trial at the start pose
            start(self.q)
        # What the plant will feel on each coming output interval (the last row held):
        # a command overwrites it from the interval it arrives at on.
        self._future = np.zeros((1, m.nu))

    @property
    def q(self) -> np.ndarray:
        return self.x[: self.model.nq].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.x[self.model.nq : 2 * self.model.nq].copy()

    def measure(self) -> Measurement:
        """The sensor's reading of the current (q, qd) (exact without a sensor)."""
        if self.sensor is None:
            return Measurement(self.t, self.q, self.qd)
        return self.sensor.measure(self.t, self.q, self.qd)

    def set_volitional(self, a_vol: np.ndarray) -> None:
        """The subject's own activation per stimulated group (n_stim,) in [0, 1], from
        the next step on (the model's a_vol parameters)."""
        v = np.asarray(a_vol, dtype=float).ravel()
        m = self.model
        if v.shape != (m.n_stim,) or not np.all(np.isfinite(v)) or np.any((v < 0) | (v > 1)):
            raise PlantError(f"a_vol must be {m.n_stim} activations in [0, 1] "
                             f"({m.stimulated}), got {a_vol!r}")
        self.p[m.volitional_slice()] = v

    # -- stepping ----------------------------------------------------------------------

    def step(self, u: np.ndarray, latency_s: float = 0.0) -> PlantStep:
        """Advance one sample; the command u (nu,) in [0, 1] reaches the muscles after
        ``latency_s`` (s, the controller's compute time: the command leaves that long
        after the sample started) plus the plant's own delay, both rounded to the output
        grid, and holds until the next command arrives. A command arriving before the
        one before it takes over from its own arrival."""
        if not (np.isfinite(latency_s) and latency_s >= 0.0):
            raise PlantError(f"latency_s must be a number >= 0 s, got {latency_s!r}")
        u = np.array(u, dtype=float).ravel()  # a copy: the delay line must own its commands
        m = self.model
        if u.shape != (m.nu,):
            raise PlantError(f"u must have {m.nu} entries ({m.u_names}), got shape {u.shape}")
        bad = ~np.isfinite(u) | (u < 0.0) | (u > 1.0)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise PlantError(
                f"stimulation intensity u[{k}] ({m.u_names[k]}) must be a number in [0, 1], "
                f"got {u[k]!r}; the safety layer clamps before the plant"
            )
        start = self.delay_steps + round(latency_s / self.output_dt)
        need = max(start, self.n_sub) + 1
        if self._future.shape[0] < need:  # extend by holding the last row
            tail = np.repeat(self._future[-1:], need - self._future.shape[0], axis=0)
            self._future = np.vstack([self._future, tail])
        self._future[start:] = u
        applied = self._future[: self.n_sub].copy()
        self._future = self._future[self.n_sub:]
        pieces, x_start, start = [], self.x, 0
        # Runs of equal intensity: one CVODES call each.
        change = np.flatnonzero(np.any(np.diff(applied, axis=0) != 0.0, axis=1)) + 1
        for stop in [*change.tolist(), self.n_sub]:
            try:
                res = self._integrator(stop - start)(
                    x0=x_start, p=np.concatenate([applied[start], self.p])
                )
            except RuntimeError as exc:
                raise PlantError(
                    f"plant integration failed at t = {self.t + start * self.output_dt:.3f} s: "
                    f"{exc}"
                ) from None
            xs_piece = np.array(res["xf"], dtype=float).T
            self._check_state(
                xs_piece[-1], f"state at t = {self.t + stop * self.output_dt:.3f} s"
            )
            pieces.append(xs_piece)
            x_start, start = xs_piece[-1], stop
        xs = np.vstack(pieces)
        t = self.t + self.output_dt * np.arange(1, self.n_sub + 1)
        self.x = xs[-1].copy()
        self.t = float(self.t + self.dt)
        return PlantStep(t=t, x=xs, u_applied=applied)

    def _check_state(self, x: np.ndarray, what: str) -> None:
        if not np.all(np.isfinite(x)):
            bad = [self.model.x_names[i] for i in np.flatnonzero(~np.isfinite(x))]
            raise PlantError(f"plant {what} is not finite in {bad}")

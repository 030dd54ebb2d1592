"""The safety layer: the one limiter between any controller and the stimulator.

The stimulation that leaves the toolbox drives current into a person, so every
command goes through :class:`SafetyLayer`: one limiter on every path to the stimulator.
A typical step of a controller::

    reason = safety.check_measurement(meas, t_now)
    if reason is not None:                         # NaN, inf, implausible, stale
        u = safety.ramp_down(u_prev)
        return safety.command(u, Status.FALLBACK_RAMP, reason)
    u, stopped = safety.rom_guard(meas.q, u_request)  # groups pushing a joint out of its RoM
    u, limited = safety.limit(u, u_prev)           # bounds, rate, device units, electrodes
    status = Status.STOPPED if stopped.any() else Status.OK
    return safety.command(u, status, limited=limited | stopped)

The RoM guard comes first so that whatever it leaves, the limiter has the last word
(the order :class:`~emsmpc.controllers.receding.RecedingHorizonController` uses).

Decisions (each is tested in tests/controllers/test_safety.py)
--------------------------------------------------
Limiter (:meth:`SafetyLayer.limit`), applied in this order per channel:

1. A request that is NaN or +-inf becomes 0 and counts as limited. A request that cannot
   be read as a float vector of shape (nu,) gives all zeros, all limited (a fallback,
   not an exception: the loop must go on). A non-finite or wrongly shaped ``u_prev``
   is read as 0 (so the next increase is at most ``du_max`` from zero).
2. Clamp to [0, cap], where cap per channel is the smallest of ``u_max`` and the
   device-unit caps below; 0 for a channel without an electrode.
3. Rate limit: an *increase* is at most ``du_max`` above ``u_prev`` per sample. A
   *decrease* is never rate-limited: stopping is always safe, so any request below
   ``u_prev`` (down to 0) is applied at once.

``limited`` is True exactly for the channels whose output differs from the request.

Device units (see :func:`emsmpc.models.muscle.stimulus`): intensity u maps linearly to
the profile's varying quantity (current in ``mode="current"``, pulse width in
``mode="pulse_width"``) and the other one is fixed, so the charge per phase is
Q(u) = u * current_ma * pulse_width_us * 1e-3 uC. The limits give three caps on u:
varying quantity <= its safety maximum, and Q(u) <= ``max_charge_uc``; each cap is the
exact quotient (e.g. 20 uC / 39 uC = 20/39 for the default profile), lowered by at most
a few ulps if rounding would put the device quantity a hair above its limit, so the
delivered current, pulse width and charge never exceed the limits even in floating
point. The *fixed* quantity cannot be reduced by u, so a fixed pulse width (current
mode) above ``max_pulse_width_us``, or a fixed current (pulse-width mode) above
``max_current_ma``, is a ConfigError when the layer is built.

The device units are computed in numpy with the same mapping as ``stimulus()`` (clip
u to [0, 1] with NaN -> 0, as CasADi's fmin/fmax do), because ``stimulus()`` on numpy
arrays goes through CasADi DMs (~0.2 ms); a test checks the two agree.

Ramp (:meth:`SafetyLayer.ramp_down`): one sample of max(u_prev - ramp_rate, 0), passed
through the same limiter. u_prev is first read through the static bounds (non-finite ->
0, [0, cap]): a u_prev above the cap cannot have been delivered, so the ramp starts
from the cap. A residual below 1e-9 (floating-point leftovers, e.g. 0.5
minus five times 0.1 is 2.8e-17) is set to 0, so a ramp from u reaches exactly 0 in
ceil(u / ramp_rate) samples.

Measurements (:meth:`SafetyLayer.check_measurement`): INVALID_MEASUREMENT when q or qd
is not a finite vector of shape (nq,), when t is not finite, when any |qd| exceeds
``max_speed_rad_s``, or when any q lies more than ``rom_plausibility_rad`` outside
[q_min, q_max]. Otherwise STALE_MEASUREMENT when the age t_now - t exceeds
``max_age_s`` in either direction (older, or from the future) or cannot be computed
(t_now not finite). A value exactly at a bound (age == max_age_s as computed, |qd| ==
max_speed_rad_s) is still accepted.
Validity is checked before age: a stale *and* NaN measurement is INVALID.

RoM guard (:meth:`SafetyLayer.rom_guard`): when a joint is measured beyond its RoM by
more than ``rom_margin_rad`` (q > q_max + margin, or q < q_min - margin; exactly at
the margin is not beyond), the groups whose sign pushes it further out are set to 0:
the sign +1 groups when above q_max, the sign -1 groups when below q_min. Groups
pushing back, and groups of other joints, are left alone. The ``stopped`` mask marks
the groups the rule blocks, whether or not their u was already 0. A non-finite angle
stops every group on that joint; q of the wrong shape stops every group. The guard
only sets channels to 0, which keeps every limit of :meth:`limit`.

:meth:`SafetyLayer.command` re-applies the stateless part of the limiter (non-finite
-> 0, clamp to [0, cap], electrode mask) as a last line, so even a u that skipped
:meth:`limit` leaves within the static bounds; channels it changes are added to
``limited``. It never raises for bad u.

Configuration (:class:`SafetyLimits`, :class:`SafetyLayer`) is validated when built:
each ConfigError names the field, the value received and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from emsmpc.checks import is_real
from emsmpc.controllers.base import Command, FallbackReason, Measurement, Status
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import DeviceProfile, muscle_group
from emsmpc.models.subject import JOINT_NAMES

__all__ = ["RAMP_ZERO_TOL", "SafetyLayer", "SafetyLimits", "device_units"]

#: A ramp residual at or below this (in u, i.e. 1.3e-7 mA on the 130 mA scale) is 0.
RAMP_ZERO_TOL = 1e-9


def _is_number(value: object) -> bool:
    return is_real(value) and math.isfinite(float(value))


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the safety layer enforces (validated at construction).

    Attributes:
        u_max: in (0, 1], intensity ceiling; one float for every group, or a tuple with
            one value per group in the layer's ``group_names`` order.
        du_max: > 0, largest *increase* of u per sample (decreases are immediate).
        ramp_rate: > 0, decrease of u per sample while ramping to zero.
        max_current_ma: mA, > 0, per-phase current limit; None: the device's maximum.
        max_pulse_width_us: us, > 0, pulse width limit; None: the device's maximum.
        max_charge_uc: uC, > 0, charge-per-phase limit; None: the device's maximum
            (max_current_ma x max_pulse_width_us x 1e-3). Device-unit limits above the
            device's own maxima are rejected when a :class:`SafetyLayer` is built.
        rom_margin_rad: rad, >= 0, how far beyond its RoM a joint may be measured
            before the groups pushing it further out are stopped.
        max_speed_rad_s: rad/s, > 0, a measured |qd| above this is implausible.
        rom_plausibility_rad: rad, > rom_margin_rad, a measured angle further than
            this beyond the RoM is implausible.
        max_age_s: s, > 0, a measurement older (or from further in the future) than
            this is stale.
    """

    u_max: float | tuple[float, ...] = 1.0
    du_max: float = 0.25
    ramp_rate: float = 0.1
    max_current_ma: float | None = None
    max_pulse_width_us: float | None = None
    max_charge_uc: float | None = None
    rom_margin_rad: float = math.radians(5.0)
    max_speed_rad_s: float = 20.0
    rom_plausibility_rad: float = math.radians(45.0)
    max_age_s: float = 0.05

    def __post_init__(self) -> None:
        u_max = self.u_max
        if isinstance(u_max, (list, tuple, np.ndarray)):
            values = tuple(u_max.tolist() if isinstance(u_max, np.ndarray) else u_max)
            if not values:
                self._fail("u_max", u_max, "a float in (0, 1] or a non-empty tuple of them")
            for v in values:
                if not (_is_number(v) and 0 < v <= 1):
                    self._fail("u_max", u_max, "in (0, 1] for every group")
            object.__setattr__(self, "u_max", tuple(float(v) for v in values))
        elif _is_number(u_max) and 0 < u_max <= 1:
            object.__setattr__(self, "u_max", float(u_max))
        else:
            self._fail("u_max", u_max, "a float in (0, 1] or a tuple of them")

        for name in ("du_max", "ramp_rate", "max_speed_rad_s", "max_age_s"):
            self._positive(name)
        for name in ("max_current_ma", "max_pulse_width_us", "max_charge_uc"):
            if getattr(self, name) is not None:
                self._positive(name, "a finite number > 0, or None (the device maximum)")
        margin = self.rom_margin_rad
        if not (_is_number(margin) and margin >= 0):
            self._fail("rom_margin_rad", margin, "a finite number >= 0")
        object.__setattr__(self, "rom_margin_rad", float(margin))
        plaus = self.rom_plausibility_rad
        if not (_is_number(plaus) and plaus > margin):
            self._fail(
                "rom_plausibility_rad", plaus, f"a finite number > rom_margin_rad={margin!r}"
            )
        object.__setattr__(self, "rom_plausibility_rad", float(plaus))

    def _positive(self, name: str, allowed: str = "a finite number > 0") -> None:
        value = getattr(self, name)
        if not (_is_number(value) and value > 0):
            self._fail(name, value, allowed)
        object.__setattr__(self, name, float(value))

    @staticmethod
    def _fail(name: str, value: object, allowed: str) -> None:
        raise ConfigError(f"safety limit {name} must be {allowed}, got {value!r}")

    def device_limits(self, device: DeviceProfile) -> tuple[float, float, float]:
        """(max current mA, max pulse width us, max charge uC) against ``device``.

        None becomes the device's maximum; a limit above the device's maximum is a
        ConfigError naming the field, the value and the device's maximum.
        """
        top_charge = device.max_current_ma * device.max_pulse_width_us * 1e-3
        out = []
        for name, top, top_name in (
            ("max_current_ma", device.max_current_ma, "max_current_ma"),
            ("max_pulse_width_us", device.max_pulse_width_us, "max_pulse_width_us"),
            ("max_charge_uc", top_charge, "max charge max_current_ma*max_pulse_width_us"),
        ):
            value = getattr(self, name)
            if value is None:
                out.append(float(top))
            elif value > top:
                self._fail(name, value, f"<= device {device.name!r} {top_name}={top!r}")
            else:
                out.append(float(value))
        return out[0], out[1], out[2]


def device_units(
    u: np.ndarray, device: DeviceProfile
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(current mA, pulse width us, charge uC) per channel: numpy twin of ``stimulus()``.

    Same mapping as :func:`emsmpc.models.muscle.stimulus` and ``charge_per_phase_uC``
    (u clipped to [0, 1], NaN read as 0), without CasADi, for the 20 ms loop.
    """
    uc = np.fmin(np.fmax(np.asarray(u, dtype=float), 0.0), 1.0)
    if device.mode == "current":
        current = uc * device.current_ma
        width = np.full_like(uc, device.pulse_width_us)
    else:
        current = np.full_like(uc, device.current_ma)
        width = uc * device.pulse_width_us
    return current, width, current * width * 1e-3


def _largest_u_within(limit: float, quantity) -> float:
    """u = limit / quantity(1) (or 1), lowered by ulps until quantity(u) <= limit.

    ``quantity(u)`` is the device quantity (linear in u) computed exactly as
    :func:`device_units` computes it; the quotient is lowered by ulps until it fits.
    """
    per_unit = quantity(1.0)
    if per_unit <= limit:
        return 1.0
    u = limit / per_unit
    while quantity(u) > limit:
        u = float(np.nextafter(u, 0.0))
    return u


class SafetyLayer:
    """The one limiter every stimulation command goes through (see the module docstring).

    Args:
        limits: the :class:`SafetyLimits`.
        group_names: the controlled muscle groups, in control-vector order (names from
            :data:`emsmpc.models.muscle.MUSCLE_GROUP_NAMES`, no repeats).
        device: the stimulator's :class:`DeviceProfile`.
        q_min, q_max: rad, (nq,) range of motion of the free joints, q_min < q_max.
        joint_names: the free joints (names from ``emsmpc.models.subject.JOINT_NAMES``),
            the order of q, q_min, q_max. Every group's joint must be among them.
        electrodes: the groups that carry electrodes (None: all of group_names). A
            channel without an electrode always outputs exactly 0.

    Attributes:
        nu, nq: number of channels and of free joints.
        u_cap: (nu,) the ceiling of u per channel (u_max and device units; 0 without an
            electrode).
        device_cap: the ceiling on u from the device-unit limits alone.
        max_current_ma, max_pulse_width_us, max_charge_uc: the enforced device limits.
        group_joint: (nu,) index into q of each group's joint; group_sign: (nu,) +-1.
        has_electrode: (nu,) bool.
    """

    def __init__(
        self,
        limits: SafetyLimits,
        group_names: Sequence[str],
        device: DeviceProfile,
        q_min: Sequence[float] | np.ndarray,
        q_max: Sequence[float] | np.ndarray,
        joint_names: Sequence[str],
        electrodes: Sequence[str] | None = None,
    ) -> None:
        if not isinstance(limits, SafetyLimits):
            raise ConfigError(f"limits must be a SafetyLimits, got {type(limits).__name__}")
        if not isinstance(device, DeviceProfile):
            raise ConfigError(f"device must be a DeviceProfile, got {type(device).__name__}")
        self.limits = limits
        self.device = device

        joint_names = tuple(joint_names)
        for j in joint_names:
            if j not in JOINT_NAMES:
                raise ConfigError(f"joint_names entries must be in {list(JOINT_NAMES)}, got {j!r}")
        if len(set(joint_names)) != len(joint_names) or not joint_names:
            raise ConfigError(f"joint_names must be non-empty without repeats, got {joint_names!r}")
        self.joint_names = joint_names
        self.nq = len(joint_names)

        self.q_min = self._rom_vector("q_min", q_min)
        self.q_max = self._rom_vector("q_max", q_max)
        for j, lo, hi in zip(joint_names, self.q_min, self.q_max, strict=True):
            if not lo < hi:
                raise ConfigError(
                    f"range of motion of {j} must have q_min < q_max, got q_min={lo!r}, "
                    f"q_max={hi!r} rad"
                )

        group_names = tuple(group_names)
        if not group_names or len(set(group_names)) != len(group_names):
            raise ConfigError(f"group_names must be non-empty without repeats, got {group_names!r}")
        joint_idx, signs = [], []
        for g in group_names:
            mg = muscle_group(g)  # ConfigError for an unknown name
            joint = JOINT_NAMES[mg.joint]
            if joint not in joint_names:
                raise ConfigError(
                    f"muscle group {g!r} acts on {joint!r}, which is not among joint_names "
                    f"{list(joint_names)}"
                )
            joint_idx.append(joint_names.index(joint))
            signs.append(mg.sign)
        self.group_names = group_names
        self.nu = len(group_names)
        self.group_joint = np.array(joint_idx, dtype=int)
        self.group_sign = np.array(signs, dtype=int)

        if electrodes is None:
            electrodes = group_names
        electrodes = tuple(electrodes)
        for e in electrodes:
            if e not in group_names:
                raise ConfigError(
                    f"electrodes entries must be among group_names {list(group_names)}, got {e!r}"
                )
        self.electrodes = electrodes
        self.has_electrode = np.array([g in electrodes for g in group_names], dtype=bool)

        if isinstance(limits.u_max, tuple):
            if len(limits.u_max) != self.nu:
                raise ConfigError(
                    f"safety limit u_max must have one value per group ({self.nu}: "
                    f"{list(group_names)}), got {len(limits.u_max)} values {limits.u_max!r}"
                )
            u_max = np.array(limits.u_max, dtype=float)
        else:
            u_max = np.full(self.nu, limits.u_max)

        self.max_current_ma, self.max_pulse_width_us, self.max_charge_uc = (
            limits.device_limits(device)
        )
        self.device_cap = self._device_cap()
        self.u_cap = np.where(self.has_electrode, np.minimum(u_max, self.device_cap), 0.0)
        self._ceiling = self.u_cap.copy()

    @classmethod
    def for_problem(
        cls,
        problem: Any,
        limits: SafetyLimits | None = None,
        electrodes: Sequence[str] | None = None,
    ) -> SafetyLayer:
        """The safety layer of a problem: its stimulated groups, its model's device
        profile (``problem.model.device``), its range of motion (q_min, q_max: (nq,) rad)
        and free joints. The one place that builds a problem's layer.

        Args:
            problem: an :class:`~emsmpc.ocp.problems.Problem` (anything with ``model``,
                ``q_min`` and ``q_max``).
            limits: the :class:`SafetyLimits`; None: ``SafetyLimits()``.
            electrodes: the groups that carry electrodes; None: every stimulated group.
        """
        m = problem.model
        return cls(SafetyLimits() if limits is None else limits, m.stimulated, m.device,
                   problem.q_min, problem.q_max, m.free_joints, electrodes)

    def set_ceiling(self, u_ceiling: Any | None) -> None:
        """A ceiling on u per channel ((nu,) or a scalar, in [0, 1]) on top of u_cap, for
        as long as it is set: it can only lower what leaves (the release at the end of
        a session ramps it to zero while the controller holds the leg at rest). None:
        back to u_cap."""
        if u_ceiling is None:
            self._ceiling = self.u_cap.copy()
            return
        c = np.broadcast_to(np.asarray(u_ceiling, dtype=float), (self.nu,))
        if not np.all(np.isfinite(c)):
            raise ConfigError(f"u_ceiling must be finite numbers in [0, 1], got {u_ceiling!r}")
        self._ceiling = np.minimum(np.clip(c, 0.0, 1.0), self.u_cap)

    @property
    def ceiling(self) -> np.ndarray:
        """(nu,) the ceiling on u now: u_cap, or lower while :meth:`set_ceiling` holds."""
        return self._ceiling.copy()

    # ------------------------------------------------------------------ construction

    def _rom_vector(self, name: str, values: Any) -> np.ndarray:
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                f"{name} must be {self.nq} finite angles (rad), got {values!r}"
            ) from None
        if arr.shape != (self.nq,) or not np.all(np.isfinite(arr)):
            raise ConfigError(
                f"{name} must be {self.nq} finite angles (rad) for {list(self.joint_names)}, "
                f"got {values!r}"
            )
        return arr

    def _device_cap(self) -> float:
        d = self.device

        def units(u: float) -> tuple[float, float, float]:
            c, w, q = device_units(np.array([u]), d)
            return float(c[0]), float(w[0]), float(q[0])

        if d.mode == "current":
            if d.pulse_width_us > self.max_pulse_width_us:
                raise ConfigError(
                    f"device {d.name!r} pulse_width_us={d.pulse_width_us!r} (fixed in current "
                    f"mode) must be <= safety max_pulse_width_us={self.max_pulse_width_us!r}"
                )
            cap_var = _largest_u_within(self.max_current_ma, lambda u: units(u)[0])
        else:
            if d.current_ma > self.max_current_ma:
                raise ConfigError(
                    f"device {d.name!r} current_ma={d.current_ma!r} (fixed in pulse_width "
                    f"mode) must be <= safety max_current_ma={self.max_current_ma!r}"
                )
            cap_var = _largest_u_within(self.max_pulse_width_us, lambda u: units(u)[1])
        cap_charge = _largest_u_within(self.max_charge_uc, lambda u: units(u)[2])
        return min(1.0, cap_var, cap_charge)

    # ------------------------------------------------------------------------ limiter

    def _vector(self, values: Any, n: int) -> np.ndarray | None:
        """values as a float (n,) array, or None if that is impossible."""
        try:
            arr = np.array(values, dtype=float)
        except (TypeError, ValueError):
            return None
        return arr if arr.shape == (n,) else None

    def _static(self, u: np.ndarray) -> np.ndarray:
        """Non-finite -> 0, clamp to [0, ceiling] (u_cap unless lowered; 0 without
        electrode)."""
        u = np.where(np.isfinite(u), u, 0.0)
        return np.minimum(np.maximum(u, 0.0), self._ceiling)

    def limit(self, u_request: Any, u_prev: Any) -> tuple[np.ndarray, np.ndarray]:
        """(u, limited): the request within every limit, and which channels changed.

        Args:
            u_request: (nu,) requested intensities (any values, NaN and inf included).
            u_prev: (nu,) the previous output, for the rate limit.
        """
        req = self._vector(u_request, self.nu)
        if req is None:
            return np.zeros(self.nu), np.ones(self.nu, dtype=bool)
        prev = self._vector(u_prev, self.nu)
        prev = np.zeros(self.nu) if prev is None else self._static(prev)
        u = np.minimum(self._static(req), prev + self.limits.du_max)
        # prev + du_max is >= 0 and prev <= u_cap, so u stays in [0, u_cap].
        limited = ~(u == req)
        return u, limited

    def ramp_down(self, u_prev: Any) -> np.ndarray:
        """One sample of the ramp to zero: max(u_prev - ramp_rate, 0), through :meth:`limit`."""
        prev = self._vector(u_prev, self.nu)
        if prev is None:
            return np.zeros(self.nu)
        prev = self._static(prev)
        target = prev - self.limits.ramp_rate
        target = np.where(target > RAMP_ZERO_TOL, target, 0.0)
        u, _ = self.limit(target, prev)
        return u

    # ------------------------------------------------------------------- measurements

    def measurement_problem(
        self, measurement: Any, t_now: float
    ) -> tuple[FallbackReason, str] | None:
        """(reason, message) if the measurement must not be used, else None."""
        invalid = FallbackReason.INVALID_MEASUREMENT
        try:
            t = float(measurement.t)
            q_raw, qd_raw = measurement.q, measurement.qd
        except (AttributeError, TypeError, ValueError):
            return invalid, f"not a measurement: {measurement!r}"
        if not math.isfinite(t):
            return invalid, f"time stamp t={t!r} is not finite"
        q = self._vector(q_raw, self.nq)
        qd = self._vector(qd_raw, self.nq)
        if q is None or qd is None:
            return invalid, f"q and qd must have shape ({self.nq},)"
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return invalid, "q or qd is not finite"
        fast = np.abs(qd) > self.limits.max_speed_rad_s
        if fast.any():
            j = int(np.argmax(fast))
            return invalid, (
                f"implausible speed of {self.joint_names[j]}: |qd|={abs(qd[j]):.4g} rad/s > "
                f"{self.limits.max_speed_rad_s:.4g}"
            )
        p = self.limits.rom_plausibility_rad
        out = (q > self.q_max + p) | (q < self.q_min - p)
        if out.any():
            j = int(np.argmax(out))
            return invalid, (
                f"implausible angle of {self.joint_names[j]}: q={q[j]:.4g} rad, more than "
                f"{p:.4g} rad outside [{self.q_min[j]:.4g}, {self.q_max[j]:.4g}]"
            )
        try:
            age = float(t_now) - t
        except (TypeError, ValueError):
            age = math.nan
        if not math.isfinite(age):
            return FallbackReason.STALE_MEASUREMENT, f"age of the measurement is {age!r}"
        if abs(age) > self.limits.max_age_s:
            return FallbackReason.STALE_MEASUREMENT, (
                f"measurement age {age:.4g} s is outside +-{self.limits.max_age_s:.4g} s"
            )
        return None

    def check_measurement(self, measurement: Measurement, t_now: float) -> FallbackReason | None:
        """INVALID_MEASUREMENT, STALE_MEASUREMENT, or None if the measurement may be used."""
        problem = self.measurement_problem(measurement, t_now)
        return None if problem is None else problem[0]

    # ---------------------------------------------------------------------- RoM guard

    def rom_guard(self, q: Any, u: Any) -> tuple[np.ndarray, np.ndarray]:
        """(u, stopped): u with 0 for every group pushing a joint further beyond its RoM.

        A joint is beyond when q > q_max + rom_margin_rad (sign +1 groups stop) or
        q < q_min - rom_margin_rad (sign -1 groups stop). ``stopped`` marks the blocked
        groups. Non-finite q_j stops every group on joint j; q of a wrong shape, all.
        """
        uu = self._vector(u, self.nu)
        if uu is None:
            return np.zeros(self.nu), np.ones(self.nu, dtype=bool)
        qq = self._vector(q, self.nq)
        if qq is None:
            return np.zeros(self.nu), np.ones(self.nu, dtype=bool)
        m = self.limits.rom_margin_rad
        qg = qq[self.group_joint]
        above = qg > self.q_max[self.group_joint] + m
        below = qg < self.q_min[self.group_joint] - m
        stopped = (above & (self.group_sign > 0)) | (below & (self.group_sign < 0))
        stopped |= ~np.isfinite(qg)
        return np.where(stopped, 0.0, uu), stopped

    # ------------------------------------------------------------------------ command

    def command(
        self,
        u: Any,
        status: Status,
        reason: FallbackReason | None = None,
        **extra: Any,
    ) -> Command:
        """The :class:`Command` for u, with ``limited`` and the device units.

        u is passed once more through the stateless bounds (non-finite -> 0, [0, u_cap],
        electrodes); channels this changes are added to ``extra["limited"]`` (default
        all False). Other keyword arguments are Command fields (solve_time_s, message...).
        """
        raw = self._vector(u, self.nu)
        if raw is None:
            out = np.zeros(self.nu)
            changed = np.ones(self.nu, dtype=bool)
        else:
            out = self._static(raw)
            changed = ~(out == raw)
        given = extra.pop("limited", None)
        given_arr = self._vector(given, self.nu) if given is not None else None
        limited = changed if given_arr is None else (given_arr != 0) | changed
        current, width, charge = device_units(out, self.device)
        return Command(
            u=out,
            status=status,
            fallback_reason=reason,
            limited=limited,
            current_ma=current,
            pulse_width_us=width,
            charge_uc=charge,
            **extra,
        )

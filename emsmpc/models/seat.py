"""The compliant seat under the thigh: smooth, unilateral, frictionless point contacts.

Seated on a therapy table the seat carries the thigh; the hip flexors cannot hold it
horizontal on their own (docs/problems.md). The thigh is a cylinder of radius r
about its long axis; contact is at the bottom of its cross-sections at fractions f of
its length. The axis point of a cross-section is the point a fraction f of the way
from the hip centre to the knee centre (fixed in the thigh frame {3}), and the lowest
point of a level cylinder is r below it whatever the thigh's rotation about its own
axis. A frictionless normal force through that lowest point acts along the plane
normal on a line through the axis, so it is applied at the axis point: this is a
rolling-cylinder contact.
(Points fixed on the thigh's skin instead would rise as the thigh rotates about its
axis, letting the thigh sink: a spurious instability of the seated pose.) For a thigh
tilted by alpha the true lowest point is r / cos(alpha) below the axis; the model's r
errs by r (1 / cos(alpha) - 1), 0.27 mm at 5 deg.

The seat is a horizontal plane: its normal ``n`` is the unit vector against gravity in
{0}, its height ``h`` is measured along ``n``. For a point p(q):

    depth       d    = h - (n . p(q) - r)        m   (> 0: the thigh is in the seat)
    depth rate  ddot = -n . J_p(q) qd            m/s
    force       F    = max(k w sp(d / w) + c ddot sig(d / w), 0)     N, along +n
    torque      tau  = J_p(q)' n F               N m (per point, summed)

with sp(x) = log(1 + e^x), sig(x) = 1 / (1 + e^-x) and the defaults of
docs/problems.md: k = 5e4 N/m, c = 300 N s/m, w = 1 mm. The outer max is ours:
the formula's damping term of a point leaving the seat fast would pull (c ddot < 0
larger than the elastic part), and a seat only pushes. The kink sits where the
contact lets go, not in the resting contact, and keeps the contact dissipative: the
power the seat adds, -F ddot, never exceeds the elastic part's -F_el ddot.

Thigh radius: de Leva gives no girth. The default 0.07 m is a placeholder [U] (a
mid-thigh circumference of about 0.44 m for an adult man; paralysed thighs are
thinner). It only moves the plane, which is placed for equilibrium anyway.

Plane height: by default it is placed so that the unstimulated leg at the start pose
rests in equilibrium at exactly its hip flexion (:func:`plane_height_for_equilibrium`):
the seat carries what gravity and the passive hip moment leave over, each point an
equal share, which fixes the depth through the inverse of the elastic law.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.checks import is_real
from emsmpc.errors import ConfigError
from emsmpc.models.chain import KinematicChain
from emsmpc.models.kinematics import frame_transforms, point_jacobian

#: Frame that carries the contact points (the thigh, frame {3} of the leg5 chain).
THIGH_FRAME = 3


@dataclass(frozen=True)
class SeatParameters:
    """The seat contact, SI units (see the module docstring).

    Attributes:
        stiffness: N/m, > 0, k (docs/problems.md: 5e4).
        damping: N s/m, >= 0, c (300).
        smoothing: m, > 0, w, width of the softplus / sigmoid (1e-3).
        point_fractions: positions of the contact points along the thigh, each in
            (0, 1] of l1 (0.2 and 0.8).
        thigh_radius: m, >= 0, radius of the thigh cylinder (0.07, [U]).
        plane_height: m along the up direction in {0}, or None to place the plane for
            equilibrium at the start pose.
    """

    stiffness: float = 5.0e4
    damping: float = 300.0
    smoothing: float = 1.0e-3
    point_fractions: tuple[float, ...] = (0.2, 0.8)
    thigh_radius: float = 0.07
    plane_height: float | None = None

    def __post_init__(self) -> None:
        for name, allowed, ok in (
            ("stiffness", "> 0 N/m", lambda v: v > 0),
            ("damping", ">= 0 N s/m", lambda v: v >= 0),
            ("smoothing", "> 0 m", lambda v: v > 0),
            ("thigh_radius", ">= 0 m", lambda v: v >= 0),
        ):
            val = getattr(self, name)
            if not (_is_number(val) and math.isfinite(val) and ok(val)):
                raise ConfigError(f"seat.{name} must be a finite number {allowed}, got {val!r}")
        if self.plane_height is not None and not (
            _is_number(self.plane_height) and math.isfinite(self.plane_height)
        ):
            raise ConfigError(
                f"seat.plane_height must be a finite number (m) or None, got {self.plane_height!r}"
            )
        fr = self.point_fractions
        if isinstance(fr, (str, bytes)) or not isinstance(fr, Sequence) or len(fr) == 0:
            raise ConfigError(
                f"seat.point_fractions must be a non-empty list of numbers in (0, 1], got {fr!r}"
            )
        for i, v in enumerate(fr):
            if not (_is_number(v) and 0 < v <= 1):
                raise ConfigError(
                    f"seat.point_fractions[{i}] must be a number in (0, 1], got {v!r}"
                )
        object.__setattr__(self, "point_fractions", tuple(float(v) for v in fr))


_is_number = is_real


def _softplus(x):
    """log(1 + e^x) without overflow."""
    return ca.fmax(x, 0.0) + ca.log1p(ca.exp(-ca.fabs(x)))


def _sigmoid(x):
    return 0.5 * (1.0 + ca.tanh(0.5 * x))


def thigh_axis(chain: KinematicChain) -> tuple[np.ndarray, np.ndarray]:
    """(3,) m each: the hip centre and the knee centre in the thigh frame {3}.

    Read off the chain at q = 0 (both are fixed in the thigh), so any thigh frame will
    do: the leg5 chain's {3} sits at the knee with z3 along the thigh, the paper
    order's at the hip with x3 along it."""
    poses = [np.array(ca.evalf(T)) for T in frame_transforms(chain, ca.DM.zeros(chain.n))]
    inv3 = np.linalg.inv(poses[THIGH_FRAME - 1])
    hip = inv3 @ np.append(chain.base_matrix[:3, 3], 1.0)
    knee = inv3 @ poses[THIGH_FRAME][:, 3]
    return hip[:3], knee[:3]


def contact_points(chain: KinematicChain, p: SeatParameters) -> list[np.ndarray]:
    """(3,) m axis points of the contact cross-sections in the thigh frame, one per
    ``point_fractions`` entry (fraction f of the way from the hip to the knee)."""
    hip, knee = thigh_axis(chain)
    return [hip + f * (knee - hip) for f in p.point_fractions]


def _geometry(
    chain: KinematicChain, gravity: Sequence[float], q: ca.SX, p: SeatParameters
) -> tuple[list[ca.SX], list[ca.SX]]:
    """Per contact: the height n . p - r of the thigh's underside (m) and its gradient
    n' J_p (1, n) (m/rad)."""
    up = ca.DM(up_direction(gravity))
    poses = frame_transforms(chain, q)
    # The axis points lie on the line from the hip centre (fixed in {0}) to the knee
    # centre (frame {4}'s origin): n . p is linear in the knee's height, and its gradient
    # the knee's, scaled (fewer nodes than each point's own transform and Jacobian).
    hip = ca.DM(chain.base_matrix[:3, 3])
    knee = poses[THIGH_FRAME][:3, 3]
    h_hip, h_knee = float(ca.dot(up, hip)), ca.dot(up, knee)
    Jv = point_jacobian(chain, poses, THIGH_FRAME, knee)[:3, :]
    g_knee = ca.mtimes(up.T, Jv)
    heights, grads = [], []
    for f in p.point_fractions:
        heights.append((1.0 - f) * h_hip + f * h_knee - p.thigh_radius)
        grads.append(f * g_knee)
    return heights, grads


def up_direction(gravity: Sequence[float]) -> np.ndarray:
    """(3,) unit vector against gravity in {0}."""
    g = np.asarray(gravity, dtype=float)
    norm = float(np.linalg.norm(g))
    if norm == 0.0:
        raise ConfigError("the seat needs gravity to define 'up', got a zero gravity vector")
    return -g / norm


def normal_force(depth, depth_rate, p: SeatParameters):
    """N, F = max(k w sp(d/w) + c ddot sig(d/w), 0) for depth d (m) and rate ddot (m/s)."""
    w = p.smoothing
    elastic = p.stiffness * w * _softplus(depth / w)
    viscous = p.damping * depth_rate * _sigmoid(depth / w)
    return ca.fmax(elastic + viscous, 0.0)


def depth_for_force(force: float, p: SeatParameters) -> float:
    """m, the static depth at which the elastic law carries ``force`` (N, > 0)."""
    if not force > 0:
        raise ConfigError(
            f"the seat can only push: the force it must carry must be > 0 N, got {force:.4g} N "
            "(the leg would rest above the seat; set seat.plane_height explicitly)"
        )
    w = p.smoothing
    y = force / (p.stiffness * w)
    # Inverse softplus log(e^y - 1), written stably for large y.
    return w * (y + math.log(-math.expm1(-y)))


@dataclass(frozen=True)
class SeatContact:
    """SX expressions of the seat at symbolic (q, qd) of a full chain.

    Attributes:
        depth: (n_points,) m.
        depth_rate: (n_points,) m/s.
        force: (n_points,) N, >= 0, along the up direction.
        torque: (n,) N m, sum of J_p' n F over the points.
        height: (n_points,) m, height n . p(q) - r of the thigh's underside at each
            contact (plane height minus depth).
    """

    depth: ca.SX
    depth_rate: ca.SX
    force: ca.SX
    torque: ca.SX
    height: ca.SX


def seat_contact(
    chain: KinematicChain,
    gravity: Sequence[float],
    q: ca.SX,
    qd: ca.SX,
    p: SeatParameters,
    plane_height: float,
) -> SeatContact:
    """The seat's depths, forces and joint torques at (q, qd), all SX."""
    depths, rates, forces = [], [], []
    torque = ca.SX.zeros(chain.n)
    heights, grads = _geometry(chain, gravity, q, p)
    for h, normal_jac in zip(heights, grads, strict=True):
        d = plane_height - h
        ddot = -ca.mtimes(normal_jac, qd)
        f = normal_force(d, ddot, p)
        torque += normal_jac.T * f
        depths.append(d)
        rates.append(ddot)
        forces.append(f)
    return SeatContact(
        depth=ca.vertcat(*depths),
        depth_rate=ca.vertcat(*rates),
        force=ca.vertcat(*forces),
        torque=torque,
        height=ca.vertcat(*heights),
    )


def plane_height_for_equilibrium(
    chain: KinematicChain,
    gravity: Sequence[float],
    q0: Sequence[float],
    hip_torque_needed: float,
    p: SeatParameters,
    hip_joint: int = 0,
) -> float:
    """m, the plane height at which the seat alone balances the hip at pose ``q0``.

    Args:
        chain, gravity: the full leg chain and gravity in {0}.
        q0: (n,) rad, the start pose (thigh on the seat).
        hip_torque_needed: N m, the hip flexion torque the seat must supply at rest
            (gravity torque g(q0) minus the passive hip moment at q0).
        p: seat parameters (plane_height is ignored).
        hip_joint: index of hip flexion in q.

    Each point carries an equal share F; F sum_i dh_i/dq_hip = hip_torque_needed fixes F,
    and the elastic law's inverse gives the depth, equal for all points when the thigh
    is level (heights differ otherwise and are taken into account point by point).
    """
    q = ca.SX.sym("q", chain.n)
    hs, grads = _geometry(chain, gravity, q, p)
    arms = [g[hip_joint] for g in grads]
    f = ca.Function("seat_geometry", [q], [ca.vertcat(*hs), ca.vertcat(*arms)])
    h_val, arm_val = (np.array(v, dtype=float).ravel() for v in f(np.asarray(q0, float)))
    lever = float(np.sum(arm_val))
    if not lever > 0:
        raise ConfigError(
            f"the seat points cannot support the hip at this pose (lever {lever:.4g} m); "
            "set seat.plane_height explicitly"
        )
    force = hip_torque_needed / lever
    depth = depth_for_force(force, p)
    # Equal force per point means equal depth: the plane sits depth above the mean height.
    return float(np.mean(h_val) + depth)

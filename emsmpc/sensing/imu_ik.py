"""IMU inverse kinematics on our chain: OpenSense's orientation objective, solved in CasADi.

Unknowns x = (pelvis_tilt, pelvis_list, pelvis_rotation, q_free): the pelvis's
orientation in ground (OpenSim's three pelvis coordinates, R = Rz Rx Ry, so a common
heading drift of all sensors is absorbed by the pelvis, as in OpenSense, whose pelvis
is free) and the free joints (locked joints stay at their angles). Per frame,

    min_x  sum_i w_i || R_i(x) - Rhat_i ||_F^2 / 2,   lo <= x <= hi,

with R_i(x) the model orientation in ground of the segment that carries IMU i (our
forward kinematics) and Rhat_i = R_ground_sensor,i R_segment_sensor,i^T its measured
orientation (the calibration's; :mod:`emsmpc.sensing.imu_setup`). ||R - Rhat||_F^2 =
4 (1 - cos theta) with theta the angle between the two, so this is OpenSense's weighted
sum of squared orientation errors up to O(theta^4), but smooth everywhere (no log map)
and with residuals linear in the model's rotation: Gauss-Newton fits it well.

The solver: projected Levenberg-Marquardt with an active set for the bounds (the range
of motion; a variable at a bound whose gradient pushes outward is held there), Marquardt
scaling, a step accepted only if it lowers the cost. :data:`ITERATIONS_PER_CALL`
iterations are one CasADi Function (SX, built once); :meth:`ImuInverseKinematics.solve`
calls it, warm-started from the previous frame, until the step is below ``xtol``.

Joint velocities from gyroscopes: with each sensor's measured angular velocity in
ground, omega_i = omega_pelvis + R_ground_0 J_omega,k(q) qd (J_omega the angular rows of
our geometric Jacobian of the segment's frame), the weighted least-squares (omega_pelvis,
qd) is one more Function (a 3 + n_free linear solve).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.spatial.transform import Rotation

from emsmpc.codegen import BufferedFunction, compiled
from emsmpc.errors import ConfigError
from emsmpc.models.kinematics import frame_transforms
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.opensim_frames import (
    PELVIS_AXES_IN_OPENSIM,
    PELVIS_COORDINATES,
    SAGITTAL_MIRROR,
    SEGMENTS,
)
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.sensing.imu_setup import segment_angular_jacobians, segment_frames

#: LM iterations unrolled in one Function call (a warm-started frame converges in one).
ITERATIONS_PER_CALL = 3
#: Bounds of the pelvis angles, rad: tilt and rotation a full turn, list short of the
#: Z-X-Y sequence's singularity at +-90 deg.
PELVIS_BOUNDS = ((-math.pi, math.pi), (-1.45, 1.45), (-math.pi, math.pi))
#: Initial and smallest Levenberg-Marquardt damping (relative to diag(J'J)).
MU_START, MU_MIN, MU_MAX = 1e-3, 1e-12, 1e8


def _rot(axis: str, angle: ca.SX) -> ca.SX:
    c, s = ca.cos(angle), ca.sin(angle)
    if axis == "x":
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == "y":
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


@dataclass(frozen=True)
class IkResult:
    """One frame's solution.

    Attributes:
        x: (3 + n_free,) pelvis tilt, list, rotation (rad) then the free joints (rad).
        q: (5,) rad, the full leg pose (locked joints at their angles).
        cost: the objective at x (0 for a perfect fit).
        rms_error_deg: deg, RMS orientation error over the sensors (from the cost).
        iterations: LM iterations run.
        converged: the last step was below xtol.
    """

    x: np.ndarray
    q: np.ndarray
    cost: float
    rms_error_deg: float
    iterations: int
    converged: bool


class ImuInverseKinematics:
    """Joint angles (and rates) from segment orientations on a :class:`LowerLimb`.

    Args:
        limb: the leg model (its chain and range of motion).
        segments: (m,) the segment of each IMU ("pelvis", "thigh", "shank", "foot").
        locked: joint name -> angle (rad) for joints held fixed (K1: all but the knee).
        weights: (m,) per-sensor weights (OpenSense's orientation weights), default 1.
        xtol: rad, convergence: the largest step of the last iteration.
        max_iterations: LM iterations per frame at most.
        compile: generate C for the two Functions (cached on disk, seconds once per
            machine and model; :mod:`emsmpc.codegen`), else run them in CasADi's VM.

    Attributes:
        compile_status: how the Functions run ("compiled", "cached", or why not).
    """

    def __init__(
        self,
        limb: LowerLimb,
        segments: Sequence[str],
        *,
        locked: Mapping[str, float] | None = None,
        weights: Sequence[float] | None = None,
        xtol: float = 1e-10,
        max_iterations: int = 60,
        compile: bool = True,
    ) -> None:
        self.limb = limb
        self.segments = tuple(segments)
        self.m = len(self.segments)
        unknown = [s for s in self.segments if s not in SEGMENTS]
        if unknown or self.m == 0:
            raise ConfigError(f"segments must be among {list(SEGMENTS)}, got {list(segments)}")
        self.locked = dict(locked or {})
        bad = [j for j in self.locked if j not in JOINT_NAMES]
        if bad:
            raise ConfigError(f"locked joints {bad} are not joints; joints are {list(JOINT_NAMES)}")
        self.free_joints = tuple(j for j in JOINT_NAMES if j not in self.locked)
        self.free_index = [JOINT_NAMES.index(j) for j in self.free_joints]
        self.nf = len(self.free_joints)
        self.nx = 3 + self.nf
        self.weights = self._checked_weights(weights)
        self.xtol = float(xtol)
        self.max_iterations = int(max_iterations)
        self.compile = bool(compile)
        self.lo = np.array([b[0] for b in PELVIS_BOUNDS] + list(limb.q_min[self.free_index]))
        self.hi = np.array([b[1] for b in PELVIS_BOUNDS] + list(limb.q_max[self.free_index]))
        self.variable_names = (*PELVIS_COORDINATES, *self.free_joints)
        self._q_locked = np.array([self.locked.get(j, 0.0) for j in JOINT_NAMES])
        self._build()

    def _checked_weights(self, weights: Sequence[float] | None) -> np.ndarray:
        if weights is None:
            return np.ones(self.m)
        w = np.asarray(weights, dtype=float).ravel()
        if w.shape != (self.m,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ConfigError(
                f"IMU weights must be {self.m} finite numbers >= 0, not all 0, got {weights!r}"
            )
        return w

    # -- the Functions ----------------------------------------------------------------

    def full_q(self, q_free: ca.SX | np.ndarray) -> ca.SX:
        parts, k = [], 0
        for j in JOINT_NAMES:
            if j in self.locked:
                parts.append(self.locked[j])
            else:
                parts.append(q_free[k])
                k += 1
        return ca.vertcat(*parts)

    def _segment_frames(self, x: ca.SX) -> tuple[ca.SX, list[ca.SX], list[ca.SX]]:
        """R_ground_0, the segments' rotations in ground, and the chain's poses."""
        P = _rot("z", x[0]) @ _rot("x", x[1]) @ _rot("y", x[2])
        R_g0 = P @ ca.DM(PELVIS_AXES_IN_OPENSIM)
        poses = frame_transforms(self.limb.chain, self.full_q(x[3:]))
        return R_g0, segment_frames(R_g0, poses, self.segments), poses

    def _build(self) -> None:
        nx, m = self.nx, self.m
        x = ca.SX.sym("x", nx)
        Rhat = ca.SX.sym("Rhat", 9 * m)  # column-major 3x3 per sensor
        w = ca.SX.sym("w", m)
        lo, hi, mu0 = ca.SX.sym("lo", nx), ca.SX.sym("hi", nx), ca.SX.sym("mu")

        def residual(xv: ca.SX) -> ca.SX:
            _, rots, _ = self._segment_frames(xv)
            return ca.vertcat(*[
                ca.sqrt(w[i]) * (ca.vec(rots[i]) - Rhat[9 * i: 9 * i + 9]) for i in range(m)
            ])

        r_fun = ca.Function("imu_residual", [x, Rhat, w], [residual(x)])
        J_fun = ca.Function("imu_jacobian", [x, Rhat, w], [ca.jacobian(residual(x), x)])
        xk, mu, moved, grad = x, mu0, ca.SX(0), ca.SX(0)
        for _ in range(ITERATIONS_PER_CALL):
            r = r_fun(xk, Rhat, w)
            J = J_fun(xk, Rhat, w)
            cost = 0.5 * ca.sumsqr(r)
            g = J.T @ r
            H = J.T @ J
            active = ca.logic_or(ca.logic_and(xk <= lo + 1e-12, g > 0),
                                 ca.logic_and(xk >= hi - 1e-12, g < 0))
            f = 1 - active
            A = (f @ f.T) * H + ca.diag(1 - f) + mu * ca.diag(f * (ca.diag(H) + 1e-9))
            D, LT, p = ca.ldl(A)
            dx = -ca.ldl_solve(f * g, D, LT, p)
            x_trial = ca.fmin(ca.fmax(xk + dx, lo), hi)
            accept = 0.5 * ca.sumsqr(r_fun(x_trial, Rhat, w)) < cost
            x_new = ca.if_else(accept, x_trial, xk)
            moved = ca.norm_inf(x_new - xk)
            grad = ca.norm_inf(f * g)
            mu = ca.if_else(accept, ca.fmax(mu / 4, MU_MIN), ca.fmin(mu * 8, MU_MAX))
            xk = x_new
        cost_end = 0.5 * ca.sumsqr(r_fun(xk, Rhat, w))
        iterate = ca.Function(
            "imu_ik_iterate", [x, Rhat, w, lo, hi, mu0], [xk, cost_end, moved, grad, mu],
            ["x", "Rhat", "w", "lo", "hi", "mu"], ["x_next", "cost", "step", "grad", "mu_next"],
        )
        # Gyro rates: unknowns (omega_pelvis in ground, qd_free).
        omega = ca.SX.sym("omega", 3 * m)  # each sensor's angular velocity in ground
        R_g0, _, poses = self._segment_frames(x)
        rows, rhs = [], []
        jacobians = segment_angular_jacobians(self.limb.chain, poses, self.segments)
        for i, Jw in enumerate(jacobians):
            Ai = ca.horzcat(ca.SX.eye(3), ca.SX.zeros(3, self.nf))
            if Jw is not None:
                Ai = ca.horzcat(ca.SX.eye(3), R_g0 @ Jw[:, self.free_index])
            rows.append(ca.sqrt(w[i]) * Ai)
            rhs.append(ca.sqrt(w[i]) * omega[3 * i: 3 * i + 3])
        A, b = ca.vertcat(*rows), ca.vertcat(*rhs)
        N = A.T @ A + 1e-12 * ca.SX.eye(3 + self.nf)
        D, LT, p = ca.ldl(N)
        v = ca.ldl_solve(A.T @ b, D, LT, p)
        rates = ca.Function(
            "imu_ik_rates", [x, omega, w], [v[3:], v[:3], ca.sumsqr(A @ v - b)],
            ["x", "omega", "w"], ["qd", "omega_pelvis", "residual"],
        )
        self.residual = r_fun
        prepare = self._prepare_function()
        self.iterate, self.rates, self.prepare = iterate, rates, prepare
        self.compile_status = "not compiled"
        if self.compile:
            ci, cr, cp = compiled(iterate), compiled(rates), compiled(prepare)
            self.iterate, self.rates, self.prepare = ci.function, cr.function, cp.function
            self.compile_status = ci.status
        self._iterate = BufferedFunction(self.iterate)
        self._rates = BufferedFunction(self.rates)
        self._prepare = BufferedFunction(self.prepare)

    def _prepare_function(self) -> ca.Function:
        """(quaternions (4m) w, x, y, z in the data's world, W (3, 3) data world -> ground,
        R_segment_sensor (9m), gyro (3m) rad/s in the sensor frames, S (3, 3) the mirror
        (identity for a right leg), s (+1, or -1 for a left leg)) -> (Rhat (9m), the
        measured segment orientations in ground; omega (3m), the sensors' angular
        velocities in ground). The per-frame arithmetic of a stream in one C call (numpy
        and scipy took 0.2 ms of a 0.4 ms frame)."""
        m = self.m
        quat, Rbs = ca.SX.sym("quat", 4 * m), ca.SX.sym("Rbs", 9 * m)
        gyro = ca.SX.sym("gyro", 3 * m)
        W, S, sgn = ca.SX.sym("W", 3, 3), ca.SX.sym("S", 3, 3), ca.SX.sym("s")
        rhat, omega = [], []
        for i in range(m):
            qi = quat[4 * i: 4 * i + 4]
            w, x, y, z = ca.vertsplit(qi / ca.norm_2(qi))
            R = ca.vertcat(
                ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
                ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
                ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
            )
            G = S @ W @ R @ S
            rhat.append(ca.vec(G @ ca.reshape(Rbs[9 * i: 9 * i + 9], 3, 3).T))
            omega.append(sgn * S @ W @ R @ gyro[3 * i: 3 * i + 3])
        return ca.Function("imu_ik_prepare", [quat, W, Rbs, gyro, S, sgn],
                           [ca.vertcat(*rhat), ca.vertcat(*omega)],
                           ["quat", "W", "Rbs", "gyro", "S", "s"], ["Rhat", "omega"])

    def prepare_frame(self, quaternions: np.ndarray, world: np.ndarray,
                      segment_sensor: np.ndarray, gyro: np.ndarray | None,
                      left: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Copies of (Rhat (9m,), omega (m, 3)) of one frame: see :meth:`_prepare_function`;
        quaternions (m, 4), world (3, 3), segment_sensor (m, 3, 3), gyro (m, 3) or None."""
        S = SAGITTAL_MIRROR if left else np.eye(3)
        out = self._prepare(np.ravel(quaternions), world,
                            np.swapaxes(segment_sensor, -1, -2).ravel(),
                            np.zeros(3 * self.m) if gyro is None else np.ravel(gyro),
                            S, -1.0 if left else 1.0)
        return out[0].copy(), out[1].reshape(self.m, 3).copy()

    # -- solving ----------------------------------------------------------------------

    def initial_x(self, q: Sequence[float] | None = None,
                  ground_0: np.ndarray | None = None) -> np.ndarray:
        """(nx,) the free joints at q (5,) rad (default the posture's default pose) and the
        pelvis at the attitude of ``ground_0`` ((3, 3) our frame {0}'s axes in ground;
        default upright, angles 0), clipped to the bounds."""
        qf = np.asarray(self.limb.q_default if q is None else q, dtype=float)[self.free_index]
        pelvis = np.zeros(3)
        if ground_0 is not None:
            P = np.asarray(ground_0, dtype=float) @ PELVIS_AXES_IN_OPENSIM.T
            pelvis = Rotation.from_matrix(P).as_euler("ZXY")  # intrinsic: Rz Rx Ry
        return np.clip(np.concatenate([pelvis, qf]), self.lo, self.hi)

    def solve(self, segment_rotations: np.ndarray, x0: np.ndarray) -> IkResult:
        """Fit one frame: (m, 3, 3) measured segment orientations in ground (or their
        (9m,) column-major stack, :meth:`prepare_frame`'s), warm start x0 (nx,).
        Iterates until the step is below ``xtol`` or ``max_iterations``."""
        R = np.asarray(segment_rotations, dtype=float)
        Rhat = R.ravel() if R.ndim == 1 else R.transpose(0, 2, 1).reshape(-1)
        x, mu, its, converged = np.clip(np.asarray(x0, float), self.lo, self.hi), MU_START, 0, False
        cost = math.inf
        while its < self.max_iterations:
            out = self._iterate(x, Rhat, self.weights, self.lo, self.hi, mu)
            x = out[0].copy()
            cost, step, grad, mu = float(out[1][0]), float(out[2][0]), float(out[3][0]), \
                float(out[4][0])
            its += ITERATIONS_PER_CALL
            if step < self.xtol:
                converged = True
                break
            if mu >= MU_MAX:  # no step lowers the cost: a (bounded) minimum
                converged = grad < 1e-8
                break
        rms = math.degrees(2 * math.asin(min(1.0, math.sqrt(
            cost / (2 * max(self.weights.sum(), 1e-300))))))
        q = self._q_locked.copy()
        q[self.free_index] = x[3:]
        return IkResult(x, q, cost, rms, its, converged)

    def joint_rates(self, x: np.ndarray, omega_ground: np.ndarray) -> np.ndarray:
        """(n_free,) rad/s from (m, 3) sensor angular velocities in ground, at x."""
        out = self._rates(x, np.asarray(omega_ground, float).reshape(-1), self.weights)
        return out[0].copy()


__all__ = ["ITERATIONS_PER_CALL", "PELVIS_BOUNDS", "IkResult", "ImuInverseKinematics"]

"""The leg as an OpenSim model (.osim), with OpenSim's own body frames and hip.

The file is written as XML text (OpenSim 4 schema, ``OpenSimDocument Version="40000"``);
OpenSim is not needed to write it. With the file, OpenSim's tools (OpenSense's
IMUPlacer and IMU inverse kinematics, the visualiser, ...) see our leg, and their
coordinates map to our joints through :data:`emsmpc.io.opensim.OPENSIM_COORDINATES`
(ours = sign x OpenSim).

Bodies, framed as gait2392 and Rajagopal2015 frame theirs (every body frame aligned
with the pelvis's, X anterior, Y up, Z right, when all coordinates are 0, i.e.
standing; :func:`~emsmpc.models.opensim_frames.opensim_body_in_link`):

* ``pelvis``: origin at our pelvis centre, the origin of frame {0}. Our frame {0} is
  fixed in it with orientation :data:`~emsmpc.models.opensim_frames.PELVIS_AXES_IN_OPENSIM`
  (a vector v0 in {0} is ``PELVIS_AXES_IN_OPENSIM @ v0`` in the pelvis body). Our
  model has no pelvis inertia; the body gets :data:`PELVIS_MASS` kg at its origin
  with the inertia :data:`PELVIS_INERTIA` (a placeholder: rotational IMU IK does not
  use masses).
* ``femur_r`` (origin at the hip centre), ``tibia_r`` (at the knee), ``calcn_r`` (at
  the ankle): the segments of our link frames {3}, {4}, {5}, whose mass, centre of mass
  and inertia are carried over into the body frame (rotated and shifted, not
  changed). The massless virtual links {1}, {2} between the intersecting hip axes have
  no body: they live inside the hip joint.

Joints (all ``CustomJoint``, rotations only, every translation a zero ``Constant``):

* ``ground_pelvis``, ground -> pelvis: ``pelvis_tilt`` about Z, ``pelvis_list`` about
  X, ``pelvis_rotation`` about Y, in that order. A CustomJoint's rotations are
  successive and body-fixed, so ``R_ground_pelvis = Rz(tilt) Rx(list) Ry(rotation)``,
  :func:`~emsmpc.models.opensim_frames.pelvis_rotation`. The pelvis origin stays at
  the ground origin.
* ``hip_r``, pelvis -> femur_r: gait2392's and Rajagopal2015's hip exactly, because our
  hip turns in their order: ``hip_flexion_r`` about Z, ``hip_adduction_r`` about X,
  ``hip_rotation_r`` about Y, each with coefficient 1; the parent offset frame sits on
  the pelvis at the hip centre, the child offset frame at the femur's origin, both
  with their body's axes. So ``R_pelvis_femur = Rz(flexion) Rx(adduction)
  Ry(rotation)``, as in those models, for every pose.
* ``knee_r`` (femur_r -> tibia_r, ``knee_angle_r``, + flexion as Rajagopal2015: about
  -Z) and ``ankle_r`` (tibia_r -> calcn_r, ``ankle_angle_r``, + dorsiflexion: about Z):
  one axis each, our DH rows' z4 and z5, with the parent offset frame at the joint
  centre and two constant (zero) rotation axes completing the set, because a
  CustomJoint wants three independent ones.

The three rotations of each joint are our DH rows' axes at q = 0 written in the parent
body's axes (their product of exponentials is the DH product for every q); the sign of
each is ``DH sign x mapping sign``, written as coefficient +1 about the axis that sign
points along. Ranges are our range of motion mapped through the mapping sign
(``hip_adduction_r`` in [-max abduction, -min abduction]); default values are
``sign x default_pose`` (our posture's default pose unless given); ``locked`` joints
get ``locked`` true and their angle as default value. The pelvis coordinates range
over +-90 deg (tilt, list) and +-180 deg (rotation), default 0. Gravity is (0, -9.81,
0) in ground.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from emsmpc.errors import ConfigError, ModelError
from emsmpc.io.opensim import OPENSIM_COORDINATES
from emsmpc.models.kinematics import fixed_transform
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.opensim_frames import PELVIS_COORDINATES, SEGMENTS, opensim_body_in_link

#: kg, the pelvis body's mass (a placeholder: our model has no pelvis inertia).
PELVIS_MASS = 1.0
#: kg m^2, the pelvis body's inertia about its origin (a 1 kg, 0.1 m radius ball).
PELVIS_INERTIA = (0.004, 0.004, 0.004)
#: m/s^2, gravity in OpenSim's ground (Y up).
GRAVITY = (0.0, -9.81, 0.0)
#: rad, ranges of the pelvis coordinates (tilt, list, rotation).
PELVIS_RANGES: dict[str, tuple[float, float]] = {
    "pelvis_tilt": (-math.pi / 2, math.pi / 2),
    "pelvis_list": (-math.pi / 2, math.pi / 2),
    "pelvis_rotation": (-math.pi, math.pi),
}
#: (joint name, parent body frame index, child body frame index) of the leg's joints:
#: the hip spans DH rows 1..3 ({0} -> {3}), the knee row 4, the ankle row 5.
LEG_JOINTS: tuple[tuple[str, int, int], ...] = (("hip", 0, 3), ("knee", 3, 4), ("ankle", 4, 5))

_SIDE = "r"
_TOL = 1e-12


def _num(x: float) -> str:
    """A float as text, round-tripping exactly; values within 1e-15 of 0 or +-1 snapped."""
    x = float(x)
    for v in (0.0, 1.0, -1.0):
        if abs(x - v) < 1e-15:
            x = v
    return repr(x + 0.0)


def _vec(values: Sequence[float] | np.ndarray) -> str:
    return " ".join(_num(v) for v in values)


def _body_fixed_xyz(R: np.ndarray) -> np.ndarray:
    """OpenSim's frame orientation: body-fixed x-y-z angles, R = Rx(a) Ry(b) Rz(c)."""
    with warnings.catch_warnings():  # gimbal lock at b = +-90 deg: any exact split will do
        warnings.simplefilter("ignore", UserWarning)
        angles = Rotation.from_matrix(R).as_euler("XYZ")
    if not np.allclose(Rotation.from_euler("XYZ", angles).as_matrix(), R, atol=1e-13):
        raise ModelError(f"cannot write rotation {R!r} as x-y-z angles")
    return angles


def _transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _inverse(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    return _transform(R.T, -R.T @ p)


def _complete_axes(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors making ``axis`` part of an orthonormal set: the other two
    coordinate axes when ``axis`` is one (as gait2392 writes its knee), else a
    right-handed completion."""
    k = int(np.argmax(np.abs(axis)))
    if abs(abs(axis[k]) - 1.0) < 1e-12:
        others = [i for i in (2, 1, 0) if i != k]
        return np.eye(3)[others[0]], np.eye(3)[others[1]]
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


class _Coordinate:
    """One OpenSim coordinate as written: name, range, default, locked, clamped."""

    def __init__(self, name: str, lo: float, hi: float, default: float, locked: bool):
        self.name, self.lo, self.hi, self.default, self.locked = name, lo, hi, default, locked

    def element(self) -> ET.Element:
        el = ET.Element("Coordinate", name=self.name)
        ET.SubElement(el, "default_value").text = _num(self.default)
        ET.SubElement(el, "default_speed_value").text = "0"
        ET.SubElement(el, "range").text = _vec((self.lo, self.hi))
        ET.SubElement(el, "clamped").text = "true"
        ET.SubElement(el, "locked").text = "true" if self.locked else "false"
        ET.SubElement(el, "prescribed_function")
        ET.SubElement(el, "prescribed").text = "false"
        return el


def _offset_frame(name: str, parent: str, T: np.ndarray) -> ET.Element:
    el = ET.Element("PhysicalOffsetFrame", name=name)
    ET.SubElement(el, "socket_parent").text = parent
    ET.SubElement(el, "translation").text = _vec(T[:3, 3])
    ET.SubElement(el, "orientation").text = _vec(_body_fixed_xyz(T[:3, :3]))
    return el


def _spatial_transform(rotations: Sequence[tuple[str | None, np.ndarray, float]]) -> ET.Element:
    """Three rotation axes (coordinate or None, axis, coefficient), zero translations."""
    st = ET.Element("SpatialTransform")
    for k, (coord, axis, coef) in enumerate(rotations, start=1):
        ta = ET.SubElement(st, "TransformAxis", name=f"rotation{k}")
        ET.SubElement(ta, "coordinates").text = coord or ""
        ET.SubElement(ta, "axis").text = _vec(axis)
        if coord is None:
            const = ET.SubElement(ta, "Constant", name="function")
            ET.SubElement(const, "value").text = "0"
        else:
            fn = ET.SubElement(ta, "LinearFunction", name="function")
            ET.SubElement(fn, "coefficients").text = _vec((coef, 0.0))
    for k, axis in enumerate(np.eye(3), start=1):
        ta = ET.SubElement(st, "TransformAxis", name=f"translation{k}")
        ET.SubElement(ta, "coordinates").text = ""
        ET.SubElement(ta, "axis").text = _vec(axis)
        const = ET.SubElement(ta, "Constant", name="function")
        ET.SubElement(const, "value").text = "0"
    return st


def _custom_joint(
    name: str, parent: str, child: str, coordinates: Sequence[_Coordinate],
    frames: Sequence[ET.Element], rotations: Sequence[tuple[str | None, np.ndarray, float]],
) -> ET.Element:
    j = ET.Element("CustomJoint", name=name)
    ET.SubElement(j, "socket_parent_frame").text = parent
    ET.SubElement(j, "socket_child_frame").text = child
    coords = ET.SubElement(j, "coordinates")
    for c in coordinates:
        coords.append(c.element())
    fr = ET.SubElement(j, "frames")
    for f in frames:
        fr.append(f)
    j.append(_spatial_transform(rotations))
    return j


def _body(name: str, mass: float, com: Sequence[float], inertia: np.ndarray) -> ET.Element:
    b = ET.Element("Body", name=name)
    ET.SubElement(b, "mass").text = _num(mass)
    ET.SubElement(b, "mass_center").text = _vec(com)
    I = np.asarray(inertia, dtype=float)
    ET.SubElement(b, "inertia").text = _vec(
        (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))
    return b


def _checked_pose(limb: LowerLimb, default_pose: Sequence[float] | None) -> np.ndarray:
    q = np.asarray(limb.q_default if default_pose is None else default_pose, dtype=float)
    if q.shape != (limb.n,) or not np.all(np.isfinite(q)):
        raise ConfigError(
            f"default_pose must be {limb.n} finite angles (rad) in the order "
            f"{list(limb.joint_names)}, got {default_pose!r}")
    return q


def _check_in_range(what: str, value: float, lo: float, hi: float) -> None:
    if not lo - _TOL <= value <= hi + _TOL:
        raise ConfigError(
            f"{what} = {math.degrees(value):.3f} deg is outside its range "
            f"[{math.degrees(lo):.3f}, {math.degrees(hi):.3f}] deg")


def osim_model_text(
    limb: LowerLimb,
    *,
    default_pose: Sequence[float] | None = None,
    locked: Mapping[str, float] | None = None,
    name: str = "emsmpc_leg5",
) -> str:
    """The .osim text of ``limb`` (see the module docstring for the model built).

    Args:
        limb: the leg (a five-joint chain with the leg5 joint names).
        default_pose: our (5,) joint angles (rad) for the coordinates' default values;
            the posture's default pose (seated: 90, 0, 0, 90, 0 deg) when None.
        locked: our joint name (or a pelvis coordinate name) -> angle (rad, our sign
            convention; OpenSim's for the pelvis): that coordinate is locked at it.
        name: the model's name.

    Raises:
        ConfigError: a pose of the wrong shape, an angle outside the range of motion,
            an unknown joint name in ``locked``.
        ModelError: a chain whose hip axes do not meet in one point.
    """
    chain = limb.chain
    mapping = {m.joint: m for m in OPENSIM_COORDINATES}
    if tuple(chain.joint_names) != tuple(m.joint for m in OPENSIM_COORDINATES):
        raise ModelError(
            f"the .osim export needs the leg5 joints {[m.joint for m in OPENSIM_COORDINATES]}"
            f", got {list(chain.joint_names)}")
    q0 = _checked_pose(limb, default_pose)
    locked = dict(locked or {})
    unknown = set(locked) - set(chain.joint_names) - set(PELVIS_COORDINATES)
    if unknown:
        raise ConfigError(
            f"locked names unknown joint(s) {sorted(unknown)}; joints are "
            f"{list(chain.joint_names)} and {list(PELVIS_COORDINATES)}")
    for i, row in enumerate(chain.joints):
        value = float(locked.get(row.name, q0[i]))
        _check_in_range(row.name, value, row.q_min, row.q_max)
        q0[i] = value

    # Coordinates of the leg joints.
    coords: list[_Coordinate] = []
    for i, row in enumerate(chain.joints):
        m = mapping[row.name]
        lo, hi = sorted((m.sign * row.q_min, m.sign * row.q_max))
        coords.append(_Coordinate(f"{m.coordinate}_{_SIDE}", lo, hi, m.sign * q0[i],
                                  row.name in locked))
    pelvis_coords = []
    for cname in PELVIS_COORDINATES:
        lo, hi = PELVIS_RANGES[cname]
        value = float(locked.get(cname, 0.0))
        _check_in_range(cname, value, lo, hi)
        pelvis_coords.append(_Coordinate(cname, lo, hi, value, cname in locked))

    # Our frames {1}..{5} at q = 0 in {0}, and each body's frame in {0} at q = 0 (OpenSim's
    # axes, at the segment's proximal joint centre): all bodies are aligned at q = 0.
    zero_pose, T = [np.eye(4)], chain.base_matrix.copy()
    for row in chain.joints:
        T = T @ fixed_transform(row)
        zero_pose.append(T)
    bodies = {0: "pelvis"}
    body_in_link = {0: opensim_body_in_link(chain, "pelvis")}
    for seg, (stem, index) in SEGMENTS.items():
        if index:
            bodies[index] = f"{stem}_{_SIDE}"
            body_in_link[index] = opensim_body_in_link(chain, seg)
    X_0_B = {k: zero_pose[k] @ body_in_link[k] for k in bodies}  # body frames in {0}

    model = ET.Element("Model", name=name)
    ground = ET.SubElement(model, "Ground", name="ground")
    ET.SubElement(ground, "attached_geometry")
    ET.SubElement(model, "gravity").text = _vec(GRAVITY)
    ET.SubElement(model, "credits").text = "emsmpc (emsmpc.io.osim_model)"
    ET.SubElement(model, "length_units").text = "meters"
    ET.SubElement(model, "force_units").text = "N"
    body_set = ET.SubElement(ET.SubElement(model, "BodySet", name="bodyset"), "objects")
    body_set.append(_body("pelvis", PELVIS_MASS, (0.0, 0.0, 0.0), np.diag(PELVIS_INERTIA)))
    for index in (3, 4, 5):
        link = chain.links[index - 1]
        X_B_link = _inverse(body_in_link[index])  # the link frame in the body frame
        R = X_B_link[:3, :3]
        com = R @ np.asarray(link.com) + X_B_link[:3, 3]
        body_set.append(_body(bodies[index], link.mass, com, R @ link.inertia_matrix @ R.T))

    joint_set = ET.SubElement(ET.SubElement(model, "JointSet", name="jointset"), "objects")
    joint_set.append(_custom_joint(
        "ground_pelvis", "/ground", "/bodyset/pelvis", pelvis_coords, (),
        [(c.name, axis, 1.0) for c, axis in zip(
            pelvis_coords, (np.array([0.0, 0, 1]), np.array([1.0, 0, 0]),
                            np.array([0.0, 1, 0])), strict=True)]))
    for jname, p, c in LEG_JOINTS:
        rows = range(p, c)  # chain.joints indices of the rows from {p} to {c}
        # Axis k (frame {k+1}'s z) and a point on it, at q = 0, in body {p}'s frame.
        rel = [_inverse(X_0_B[p]) @ zero_pose[k + 1] for k in rows]
        centre = rel[0][:3, 3]
        for k, Tk in zip(rows, rel, strict=True):
            off = Tk[:3, 3] - centre
            if np.linalg.norm(off - (off @ Tk[:3, 2]) * Tk[:3, 2]) > 1e-9:
                raise ModelError(
                    f"joint {chain.joints[k].name!r}: the {jname} axes do not meet in one "
                    "point, so they cannot form one rotational OpenSim joint")
        X_pP = _transform(np.eye(3), centre)                # parent offset frame in body {p}
        X_cC = _inverse(X_0_B[c]) @ X_0_B[p] @ X_pP          # child offset frame in body {c}
        rotations: list[tuple[str | None, np.ndarray, float]] = []
        for k, Tk in zip(rows, rel, strict=True):
            row = chain.joints[k]
            axis, coef = Tk[:3, 2], float(row.sign * mapping[row.name].sign)
            if coef < 0:  # written as +1 about the opposite axis: OpenSim's own form
                axis, coef = -axis, -coef
            rotations.append((coords[k].name, axis, coef))
        if len(rotations) == 1:
            rotations += [(None, v, 0.0) for v in _complete_axes(rotations[0][1])]
        parent, child = bodies[p], bodies[c]
        joint_set.append(_custom_joint(
            f"{jname}_{_SIDE}", f"{parent}_offset", f"{child}_offset",
            [coords[k] for k in rows],
            (_offset_frame(f"{parent}_offset", f"/bodyset/{parent}", X_pP),
             _offset_frame(f"{child}_offset", f"/bodyset/{child}", X_cC)),
            rotations))

    doc = ET.Element("OpenSimDocument", Version="40000")
    doc.append(model)
    ET.indent(doc, space="\t")
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(doc, encoding="unicode") + "\n"


def write_osim(
    path: str | Path,
    limb: LowerLimb,
    *,
    default_pose: Sequence[float] | None = None,
    locked: Mapping[str, float] | None = None,
    name: str = "emsmpc_leg5",
) -> Path:
    """Write :func:`osim_model_text` to ``path`` (its folder created); returns the path.
    ConfigError naming the path when it cannot be written."""
    text = osim_model_text(limb, default_pose=default_pose, locked=locked, name=name)
    out = Path(path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    except OSError as exc:
        raise ConfigError(f"cannot write the OpenSim model to {str(out)!r}: {exc}") from None
    return out


__all__ = [
    "GRAVITY",
    "LEG_JOINTS",
    "PELVIS_INERTIA",
    "PELVIS_MASS",
    "PELVIS_RANGES",
    "osim_model_text",
    "write_osim",
]

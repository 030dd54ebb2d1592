"""URDF export of a :class:`KinematicChain`.

Root link = frame {0} (the pelvis). One revolute joint per DoF, named as the
chain's joints, whose URDF position is q itself: each DH row factors as

    RotX(alpha) TransX(a) RotZ(sign q + offset) TransZ(d)
      = [RotX(alpha) TransX(a) RotZ(offset) TransZ(d)] RotZ(sign q),

so the bracket is the joint origin and (0, 0, sign) the axis (translations
along z commute with rotations about z). Each child link frame is DH frame
{i}; link inertias are about the COM, in link axes. The tip row becomes a
fixed joint to a massless link named after the tip frame ("toe").
"""

from __future__ import annotations

import warnings
from xml.etree import ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from emsmpc.models.chain import KinematicChain
from emsmpc.models.kinematics import fixed_transform


def _origin(parent: ET.Element, T: np.ndarray) -> None:
    # URDF rpy is fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r) = scipy's extrinsic "xyz".
    # At pitch = +-90 deg (several rows here) the split of roll and yaw is not unique;
    # scipy picks one that reproduces R exactly and warns, which is harmless here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    ET.SubElement(
        parent,
        "origin",
        xyz=" ".join(f"{v:.17g}" for v in T[:3, 3]),
        rpy=" ".join(f"{v:.17g}" for v in rpy),
    )


def chain_to_urdf(chain: KinematicChain, name: str = "emsmpc_leg5") -> str:
    """URDF text of ``chain``; joint positions equal the chain's q (rad)."""
    robot = ET.Element("robot", name=name)
    ET.SubElement(robot, "link", name=chain.base_name)
    parent = chain.base_name
    for i, (row, link) in enumerate(zip(chain.joints, chain.links, strict=True)):
        child = ET.SubElement(robot, "link", name=link.name)
        if link.mass > 0.0:
            inertial = ET.SubElement(child, "inertial")
            _origin(inertial, np.block([[np.eye(3), np.reshape(link.com, (3, 1))],
                                        [np.zeros((1, 3)), np.ones((1, 1))]]))
            ET.SubElement(inertial, "mass", value=f"{link.mass:.17g}")
            I = link.inertia_matrix
            ET.SubElement(
                inertial,
                "inertia",
                ixx=f"{I[0, 0]:.17g}", ixy=f"{I[0, 1]:.17g}", ixz=f"{I[0, 2]:.17g}",
                iyy=f"{I[1, 1]:.17g}", iyz=f"{I[1, 2]:.17g}", izz=f"{I[2, 2]:.17g}",
            )
        joint = ET.SubElement(robot, "joint", name=row.name, type="revolute")
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=link.name)
        T = fixed_transform(row)
        if i == 0:
            T = chain.base_matrix @ T
        _origin(joint, T)
        ET.SubElement(joint, "axis", xyz=f"0 0 {row.sign}")
        ET.SubElement(
            joint, "limit", lower=f"{row.q_min:.17g}", upper=f"{row.q_max:.17g}",
            effort="1000", velocity="100",
        )
        parent = link.name
    ET.SubElement(robot, "link", name=chain.tip.name)
    tip = ET.SubElement(robot, "joint", name=f"{chain.tip.name}_fixed", type="fixed")
    ET.SubElement(tip, "parent", link=parent)
    ET.SubElement(tip, "child", link=chain.tip.name)
    _origin(tip, fixed_transform(chain.tip))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"

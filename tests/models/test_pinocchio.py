"""Agreement with Pinocchio on the exported URDF: the independent oracle of the dynamics.

Conservation and symmetry alone cannot tell C from its transpose; Pinocchio's
CRBA, RNEA and frame Jacobians, computed by different algorithms from the
URDF text, can. Relative error below 1e-9 on 200 random states.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import as_array, random_states

from emsmpc.io.urdf_files import write_urdf
from emsmpc.models import LowerLimb, Subject

pin = pytest.importorskip("pinocchio", reason="the dev extra installs pin (Pinocchio)")

REL = 1e-9


def close(ours, theirs, what):
    ours, theirs = np.asarray(ours, float), np.asarray(theirs, float)
    scale = max(1.0, np.abs(theirs).max())
    err = np.abs(ours - theirs).max() / scale
    assert err < REL, f"{what}: relative error {err:.2e} >= {REL:.0e}"
    return err


@pytest.fixture(scope="module", params=["seated", "supine"])
def pair(request, tmp_path_factory):
    subject = Subject(mass=68.0, height=1.68, sex="female")
    leg = LowerLimb(subject, posture=request.param)
    path = tmp_path_factory.mktemp("urdf") / "leg.urdf"
    write_urdf(leg, path)
    model = pin.buildModelFromUrdf(str(path))
    model.gravity.linear = leg.gravity
    return leg, model


def test_urdf_structure(pair):
    leg, model = pair
    assert model.nq == model.nv == leg.n
    assert tuple(model.names)[1:] == leg.joint_names
    assert model.existFrame("toe")
    np.testing.assert_allclose(model.lowerPositionLimit, leg.q_min)
    np.testing.assert_allclose(model.upperPositionLimit, leg.q_max)
    total = sum(inertia.mass for inertia in model.inertias)
    assert total == pytest.approx(sum(s.mass for s in leg.segments.values()), rel=1e-12)


def test_agreement_on_random_states(pair):
    leg, model = pair
    data = model.createData()
    toe = model.getFrameId("toe")
    frames = [model.getFrameId(name) for name in leg.joint_names] + [toe]
    jac = [leg.jacobian(k) for k in range(1, leg.n + 2)]
    worst = {}
    for q, qd, qdd in random_states(leg, 200, seed=42):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, q)
        poses = leg.forward_kinematics(q)
        for k, fid in enumerate(frames):
            T = as_array(poses[k])
            worst["fk"] = max(worst.get("fk", 0), close(T, data.oMf[fid].homogeneous, "FK"))
            J_pin = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            worst["J"] = max(worst.get("J", 0), close(as_array(jac[k](q)), J_pin, "Jacobian"))
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        worst["crba"] = max(worst.get("crba", 0), close(as_array(leg.mass_matrix(q)), M, "CRBA"))
        nle = pin.nonLinearEffects(model, data, q, qd)
        worst["nle"] = max(worst.get("nle", 0),
                           close(as_array(leg.nonlinear_effects(q, qd)), nle, "NLE"))
        g = pin.computeGeneralizedGravity(model, data, q)
        worst["g"] = max(worst.get("g", 0), close(as_array(leg.gravity_torque(q)), g, "gravity"))
        tau = pin.rnea(model, data, q, qd, qdd)
        worst["rnea"] = max(worst.get("rnea", 0),
                            close(as_array(leg.inverse_dynamics(q, qd, qdd)), tau, "RNEA"))
        aba = pin.aba(model, data, q, qd, tau)
        worst["aba"] = max(worst.get("aba", 0),
                           close(as_array(leg.forward_dynamics(q, qd, tau)), aba, "ABA"))
        # The Lagrangian route (Christoffel C), not only the recursive one, must match too.
        Cqd = as_array(leg.coriolis_matrix(q, qd)) @ qd
        worst["C"] = max(worst.get("C", 0), close(Cqd + as_array(leg.gravity_torque(q)), nle, "C"))
    print("worst relative errors vs Pinocchio:", {k: f"{v:.1e}" for k, v in worst.items()})

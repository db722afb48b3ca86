"""The rigid-body UVMS as a Pinocchio model (free-flyer vehicle + three revolute joints).

Conventions, so that Pinocchio's quantities equal jaxuvms's without any transformation:
  * The free-flyer joint frame is the vehicle body frame (origin at the vehicle's centre of
    mass); Pinocchio's free-flyer velocity ``v = [linear, angular]`` is expressed in that local
    frame, which is exactly ``xi[:6] = [u v w p q r]``. Joint velocities are ``dq``.
  * Configuration ``[x y z, quaternion (x, y, z, w) of Rz(psi) Ry(theta) Rx(phi), q1 q2 q3]``.
  * Gravity is ``[0, 0, +g]``: NED, z down.
  * Joint 1: placement ``(R_0^B, r_b0)`` on the vehicle, revolute about its z. Joint 2:
    placement ``(Ry(-pi/2), [0, 0, L1])`` on link 1, revolute about y. Joint 3: placement
    ``(I, [L2, 0, 0])`` on link 2, revolute about y. Link centres at mid-length.
So ``M`` (crba), ``nonLinearEffects`` and ``aba`` compare directly with ``mass_matrix``,
``bias_forces`` and ``forward_dynamics`` of ``rigid_body_only(params)``.

``pinocchio_model(structure, params)`` builds the same for any ``dynamics.model`` structure:
a free-flyer (floating base: its joint frame is body 0's frame) or the universe (fixed base),
then one joint per ``Joint`` on its parent body's joint, placed at
``(joint_rotation, joint_position)``, revolute or prismatic about/along its axis (Pinocchio's
``RX``/``RY``/``RZ``/``PX``/... for coordinate axes, the unaligned joints otherwise), each
body's inertia at its ``com``, and an operational frame ``"tool"`` at ``tool_position`` on the
last body (``chain.end_effector_position``). Hydrodynamics are ignored. Configuration: floating
``pinocchio_configuration(zeta)``, fixed ``zeta`` itself; velocities are ``xi``.
"""

from __future__ import annotations

import numpy as np

from jaxuvms.dynamics.model import Structure
from jaxuvms.interop._frames import body_to_world, rot_y


def _require_pin():
    try:
        import pinocchio as pin
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("the Pinocchio interop needs `pip install pin`") from exc
    return pin


def pinocchio_model(params, model_params=None):
    """Build the ``pinocchio.Model`` of the rigid bodies (water is ignored): of the seed's
    ``UVMSParams`` ``params``, or, called as ``pinocchio_model(structure, model_params)``, of
    any ``dynamics.model.Structure`` with its ``ModelParams`` (one member, not batched)."""
    pin = _require_pin()
    if isinstance(params, Structure):
        return _generic_model(pin, params, model_params)
    if model_params is not None:
        raise TypeError("pinocchio_model(params) takes UVMSParams alone; a second argument "
                        "needs a Structure first")
    mass = np.asarray(params.mass, dtype=float)
    inertia = np.asarray(params.inertia, dtype=float)
    lengths = np.asarray(params.link_length, dtype=float)
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, float(params.gravity)])
    placements = [
        pin.SE3(np.asarray(params.base_rotation, float), np.asarray(params.base_position, float)),
        pin.SE3(rot_y(-np.pi / 2), np.array([0.0, 0.0, lengths[0]])),
        pin.SE3(np.eye(3), np.array([lengths[1], 0.0, 0.0])),
    ]
    joints = [pin.JointModelRZ(), pin.JointModelRY(), pin.JointModelRY()]
    coms = [
        np.array([0.0, 0.0, lengths[0] / 2]),
        np.array([lengths[1] / 2, 0.0, 0.0]),
        np.array([lengths[2] / 2, 0.0, 0.0]),
    ]
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "vehicle")
    model.appendBodyToJoint(parent, pin.Inertia(mass[0], np.zeros(3), inertia[0]),
                            pin.SE3.Identity())
    for i in range(3):
        parent = model.addJoint(parent, joints[i], placements[i], f"joint{i + 1}")
        model.appendBodyToJoint(parent, pin.Inertia(mass[i + 1], coms[i], inertia[i + 1]),
                                pin.SE3.Identity())
    model.addFrame(pin.Frame("end_effector", parent, parent,
                             pin.SE3(np.eye(3), np.array([lengths[2], 0.0, 0.0])),
                             pin.FrameType.OP_FRAME))
    return model


def pinocchio_configuration(zeta):
    """Pinocchio ``q`` (10,) for jaxuvms ``zeta`` (9,)."""
    pin = _require_pin()
    zeta = np.asarray(zeta, dtype=float)
    rot = body_to_world(zeta[3:6])
    quat = pin.Quaternion(rot).coeffs()  # x, y, z, w
    return np.concatenate([zeta[:3], quat, zeta[6:]])


def _generic_joint(pin, joint):
    k = joint.coordinate_axis
    axis = np.asarray(joint.axis, dtype=float)
    if joint.kind == "revolute":
        return (pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)[k]() if k is not None \
            else pin.JointModelRevoluteUnaligned(axis)
    return (pin.JointModelPX, pin.JointModelPY, pin.JointModelPZ)[k]() if k is not None \
        else pin.JointModelPrismaticUnaligned(axis)


def _generic_model(pin, structure, params):
    f = lambda name: np.asarray(getattr(params, name), dtype=float)  # noqa: E731
    mass, com, inertia = f("mass"), f("com"), f("inertia")
    position, rotation = f("joint_position"), f("joint_rotation")
    if mass.shape != (structure.n_bodies,):
        raise ValueError(f"params.mass: expected shape ({structure.n_bodies},) (one member), "
                         f"got {mass.shape}")
    for j, parent in enumerate(structure.parents):
        ancestors, body = [], j  # body j (the previous joint's child) and its ancestors
        while True:
            ancestors.append(body)
            if body == 0:
                break
            body = structure.parents[body - 1]
        if parent not in ancestors:
            raise ValueError(
                f"parents[{j}] = {parent}: Pinocchio numbers a tree depth first (every "
                f"subtree's velocities contiguous); a joint's parent must be the previous "
                f"joint's child or one of its ancestors {ancestors}")
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, float(params.gravity)])
    body_joint = [0] * structure.n_bodies  # Pinocchio joint id carrying each body
    if structure.base == "floating":
        body_joint[0] = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(),
                                       structure.bodies[0])
        model.appendBodyToJoint(body_joint[0], pin.Inertia(mass[0], com[0], inertia[0]),
                                pin.SE3.Identity())
    for j, joint in enumerate(structure.joints):
        placement = pin.SE3(rotation[j], position[j])
        jid = model.addJoint(body_joint[structure.parents[j]], _generic_joint(pin, joint),
                             placement, joint.name)
        body_joint[j + 1] = jid
        model.appendBodyToJoint(jid, pin.Inertia(mass[j + 1], com[j + 1], inertia[j + 1]),
                                pin.SE3.Identity())
    tip = body_joint[-1]
    model.addFrame(pin.Frame("tool", tip, tip, pin.SE3(np.eye(3), f("tool_position")),
                             pin.FrameType.OP_FRAME))
    return model

"""A Franka Emika Panda built from primitive geoms with the published kinematic parameters.

Kinematics: Franka's published modified (Craig) Denavit-Hartenberg table; joint limits, torque
limits and the flange/hand offsets from the Franka datasheet. Masses, centres of mass and inertia
tensors per link from the published identification (Gaz et al., RA-L 2019, as used by the
public franka_description), rounded; the geometry is capsules and boxes of about the links'
size, so collisions are approximate. No mesh files are needed (everything is built offline).

Body frames coincide with the DH frames: body ``link{i}`` sits at the origin of DH frame i and
its hinge ``joint{i}`` turns about its local z. A site ``tcp`` marks the controlled point of the
tool: between the Franka Hand's fingertips (0.1034 m from the flange), at the wiper's face, or at
the centre of the dressing ring (which hangs beside the hand, its plane normal to tool x).

All names are prefixed by ``prefix`` (:func:`ptcore.sim.robot.attach_robot` attaches the robot
with the prefix ``panda/``, so that its names do not clash with the scene's).
"""

from __future__ import annotations

import mujoco
import numpy as np

# (a, d, alpha) per joint i, modified DH: T_{i-1,i} = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)
DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D = 0.107
HAND_TCP = 0.1034
JOINT_LIMITS = (
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
)
TORQUE_LIMITS = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
HOME = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)

# mass, CoM (link frame), inertia (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) about the CoM; Gaz et al. 2019
INERTIAL = (
    (4.970684, (0.003875, 0.002081, -0.04762), (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169)),
    (0.646926, (-0.003141, -0.02872, 0.003495), (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704)),
    (3.228604, (0.027518, 0.039252, -0.066502), (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805)),
    (3.587895, (-0.05317, 0.104419, 0.027454), (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641)),
    (1.225946, (-0.011953, 0.041065, -0.038437), (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229)),
    (1.666555, (0.060149, -0.014117, -0.010517), (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341)),
    (0.735522, (0.010517, -0.004252, 0.061597), (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741)),
)
HAND_MASS = 0.73
FINGER_MASS = 0.015

# Capsules (from, to, radius) per link in its own frame: roughly the Panda's silhouette.
_LINK_GEOMS = (
    (((0, 0, -0.19), (0, 0, -0.06), 0.06),),
    (((0, 0, -0.06), (0, 0, 0.06), 0.06), ((0, 0, 0), (0, -0.12, 0), 0.06)),
    (((0, 0, -0.22), (0, 0, -0.06), 0.055), ((0, 0, -0.06), (0, 0, 0.05), 0.055)),
    (((0, 0, -0.05), (0, 0, 0.05), 0.055), ((0, 0, 0), (-0.0825, 0.06, 0), 0.055)),
    (((0, 0, -0.27), (0, 0, -0.1), 0.05), ((0, 0.08, -0.1), (0, 0.08, -0.02), 0.035)),
    (((0, 0, -0.04), (0, 0, 0.02), 0.05), ((0, 0, 0), (0.088, 0, 0), 0.045)),
    (((0, 0, -0.02), (0, 0, 0.08), 0.045),),
)
WIPER_EXTENSION, WIPER_TRAVEL, WIPER_STIFFNESS = 0.035, 0.045, 400.0  # m, m, N/m
WIPER_PAD_RADIUS, WIPER_PAD_HALF_HEIGHT = 0.03, 0.01  # m
ROBOT_GROUP = 2  # robot geoms collide with the world (conaffinity 1) but not with each other
TOOLS = ("gripper", "wiper", "ring", "none")


def _rotx(a: float) -> np.ndarray:
    return np.array([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])  # MuJoCo quaternion w x y z


def dh_forward(q) -> np.ndarray:
    """Flange pose (4, 4) in the base frame from the DH table (for checking the model)."""
    T = np.eye(4)
    for (a, d, alpha), qi in zip(DH + ((0.0, FLANGE_D, 0.0),), tuple(q) + (0.0,), strict=False):
        ca, sa, cq, sq = np.cos(alpha), np.sin(alpha), np.cos(qi), np.sin(qi)
        Ti = np.array([[cq, -sq, 0, a], [sq * ca, cq * ca, -sa, -d * sa], [sq * sa, cq * sa, ca, d * ca], [0, 0, 0, 1]])
        T = T @ Ti
    return T


def _add_capsule(body, p0, p1, radius, rgba, collide: bool):
    g = body.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = np.array([*p0, *p1], dtype=np.float64)
    g.size = np.array([radius, 0, 0])
    g.rgba = rgba
    g.mass = 0.0
    g.contype = ROBOT_GROUP if collide else 0
    g.conaffinity = 0
    return g


def build_panda(
    tool: str = "gripper",
    prefix: str = "",
    ring_radius: float = 0.1,
    ring_stiffness: float | None = 3.0,
    collide_from_link: int = 4,
    gravity_compensation: bool = False,
) -> mujoco.MjSpec:
    """The arm with a tool as a standalone :class:`mujoco.MjSpec` (root body ``{prefix}link0``).

    tool: ``gripper`` (Franka Hand, two position-controlled fingers, actuator ``{prefix}fingers``
    commanding the opening in metres), ``wiper`` (a cylindrical pad on a compliant spring slide
    along the tool axis, for cleaning), ``ring`` (a rigid ring of capsules in the tool x-y plane, the
    sleeve of the dressing task; with ``ring_stiffness`` (Nm/rad) its plane may tilt against a spring,
    None makes it rigid; the tcp is the ring's nominal centre on the hand), ``none`` (a site at the
    flange). Links below
    ``collide_from_link`` have no collision geometry (they only ever touch the table top).
    Joint torque actuators ``{prefix}tau{i}`` (i = 1..7, gear 1, the Panda's torque limits).
    ``gravity_compensation``: the links and the flange (with the hand) carry MuJoCo's ``gravcomp``
    and the arm joints clamp their total actuator force (gravity compensation included) to the
    torque limits, for :class:`ptcore.sim.robot.NativeImpedanceController`; the tool's moving
    parts (fingers, wiper pad, ring) are not compensated, as with ``qfrc_bias`` on the arm dofs.
    """
    if tool not in TOOLS:
        raise ValueError(f"tool: {tool!r} is not one of {TOOLS}")
    spec = mujoco.MjSpec()
    spec.modelname = "panda"
    spec.compiler.degree = False  # joint ranges below are radians
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    grey = np.array([0.92, 0.92, 0.95, 1.0])
    dark = np.array([0.25, 0.25, 0.28, 1.0])

    base = spec.worldbody.add_body()
    base.name = f"{prefix}link0"
    base.mass = 2.81
    base.ipos = np.array([-0.025, 0.0, 0.06])
    base.inertia = np.array([0.02, 0.02, 0.02])
    base.explicitinertial = True
    g = base.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size = np.array([0.07, 0.07, 0])
    g.pos = np.array([-0.02, 0, 0.07])
    g.rgba = grey
    g.contype = 0
    g.conaffinity = 0
    g.mass = 0.0

    parent = base
    for i in range(1, len(DH) + 1):
        parent = _add_link(parent, i, prefix, grey if i % 2 else dark, i >= collide_from_link, gravity_compensation)

    flange = parent.add_body()
    flange.name = f"{prefix}flange"
    flange.pos = np.array([0.0, 0.0, FLANGE_D])
    # The Franka Hand is mounted turned by -45 degrees about the flange axis.
    flange.quat = np.array([np.cos(-np.pi / 8), 0.0, 0.0, np.sin(-np.pi / 8)])
    _add_tool(spec, flange, tool, prefix, ring_radius, ring_stiffness)
    _add_hand_camera(flange, prefix)
    if gravity_compensation:
        flange.gravcomp = 1.0

    for i, lim in enumerate(TORQUE_LIMITS, start=1):
        act = spec.add_actuator()
        act.name = f"{prefix}tau{i}"
        act.target = f"{prefix}joint{i}"
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gainprm[0] = 1.0
        act.ctrlrange = np.array([-lim, lim])
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return spec


def _add_link(parent, i: int, prefix: str, rgba, collide: bool, gravity_compensation: bool):
    """Link ``i`` (1..7) on ``parent``: its body placed by the DH row, inertia, hinge ``{prefix}joint{i}`` and
    capsules; returns the body."""
    (a, d, alpha), (lo, hi), (m, com, inertia) = DH[i - 1], JOINT_LIMITS[i - 1], INERTIAL[i - 1]
    body = parent.add_body()
    body.name = f"{prefix}link{i}"
    body.pos = np.array([a, -np.sin(alpha) * d, np.cos(alpha) * d])
    body.quat = _rotx(alpha)
    body.mass = m
    body.ipos = np.array(com)
    body.fullinertia = np.array(inertia)
    body.explicitinertial = True
    j = body.add_joint()
    j.name = f"{prefix}joint{i}"
    j.type = mujoco.mjtJoint.mjJNT_HINGE
    j.axis = np.array([0.0, 0.0, 1.0])
    j.range = np.array([lo, hi])
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.armature = 0.1
    j.damping = np.array([0.5, 0.0, 0.0])
    if gravity_compensation:
        body.gravcomp = 1.0
        j.actgravcomp = True
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.actfrcrange = np.array([-TORQUE_LIMITS[i - 1], TORQUE_LIMITS[i - 1]])
    for p0, p1, r in _LINK_GEOMS[i - 1]:
        _add_capsule(body, p0, p1, r, rgba, collide=collide)
    return body


# The camera on the hand (a wrist camera like a RealSense on the Franka Hand): beside the hand, off the
# fingers' plane, looking down the tool axis at what the tool is about to touch; visual only.
HAND_CAMERA = {"position": (0.07, 0.0, 0.04), "target": (0.0, 0.0, 0.3), "fovy_deg": 60.0}


def _add_hand_camera(flange, prefix: str) -> None:
    pos, target = np.asarray(HAND_CAMERA["position"], float), np.asarray(HAND_CAMERA["target"], float)
    forward = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(forward, [1.0, 0.0, 0.0])  # image up towards the camera's side of the hand
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    cam = flange.add_camera()
    cam.name = f"{prefix}hand_camera"
    cam.pos = pos
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = np.concatenate([right, up])
    cam.fovy = float(HAND_CAMERA["fovy_deg"])


def _add_tool(spec, flange, tool, prefix, ring_radius, ring_stiffness=None):
    """The tool on the flange (one of :data:`TOOLS`) with its ``{prefix}tcp`` site."""
    if tool == "none":
        s = flange.add_site()
        s.name = f"{prefix}tcp"
    elif tool == "gripper":
        _add_gripper(spec, flange, prefix)
    elif tool == "wiper":
        _add_wiper(flange, prefix)
    elif tool == "ring":
        _add_ring(flange, prefix, ring_radius, ring_stiffness)


# the finger pads' colour
_PAD_RGBA = np.array([0.2, 0.2, 0.22, 1.0])


def _add_gripper(spec, flange, prefix):
    """The Franka Hand: two mirrored fingers and the position servo ``{prefix}fingers`` of their opening."""
    flange.mass = HAND_MASS
    flange.ipos = np.array([0.0, 0.0, 0.03])
    flange.inertia = np.array([0.0025, 0.0006, 0.0025])
    flange.explicitinertial = True
    g = flange.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = np.array([0.025, 0.1, 0.03])
    g.pos = np.array([0.0, 0.0, 0.035])
    g.rgba = np.array([0.92, 0.92, 0.95, 1.0])
    g.contype, g.conaffinity, g.mass = ROBOT_GROUP, 0, 0.0
    for side, sign in (("left", 1.0), ("right", -1.0)):
        _add_finger(flange, prefix, side, sign)
    # Fingers mirror each other (the real hand's mechanical coupling).
    eq = spec.add_equality()
    eq.type = mujoco.mjtEq.mjEQ_JOINT
    eq.name1 = f"{prefix}finger_left"
    eq.name2 = f"{prefix}finger_right"
    eq.data[:5] = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    act = spec.add_actuator()
    act.name = f"{prefix}fingers"
    act.target = f"{prefix}finger_left"
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    # ctrl = opening (m) = 2 * finger_left; position servo with the hand's force limit
    act.gainprm[0] = 2000.0
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.biasprm[:3] = np.array([0.0, -4000.0, -50.0])
    act.gear[0] = 1.0
    act.ctrlrange = np.array([0.0, 0.08])
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = np.array([-70.0, 70.0])
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    s = flange.add_site()
    s.name = f"{prefix}tcp"
    s.pos = np.array([0.0, 0.0, HAND_TCP])


def _add_finger(flange, prefix, side, sign):
    """One finger of the hand: a slide joint along the tool y axis and a frictional pad."""
    f = flange.add_body()
    f.name = f"{prefix}finger_{side}"
    f.pos = np.array([0.0, 0.0, 0.0584])
    f.mass = FINGER_MASS
    f.inertia = np.array([2e-6, 2e-6, 1e-6])
    f.explicitinertial = True
    j = f.add_joint()
    j.name = f"{prefix}finger_{side}"
    j.type = mujoco.mjtJoint.mjJNT_SLIDE
    j.axis = np.array([0.0, sign, 0.0])
    j.range = np.array([0.0, 0.04])
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.damping = np.array([5.0, 0.0, 0.0])
    j.armature = 0.05
    pad = f.add_geom()
    pad.name = f"{prefix}pad_{side}"
    pad.type = mujoco.mjtGeom.mjGEOM_BOX
    pad.size = np.array([0.01, 0.006, 0.022])
    pad.pos = np.array([0.0, sign * 0.006, 0.045 - 0.0])
    pad.rgba = _PAD_RGBA
    pad.friction = np.array([1.5, 0.01, 0.001])
    pad.condim = 4
    pad.contype, pad.conaffinity, pad.mass = ROBOT_GROUP, 0, 0.0
    pad.solref = np.array([0.005, 1.0])


def _add_wiper(flange, prefix):
    """A sponge on a soft spring slide along the tool axis (the cleaning task's tool)."""
    # A sponge on a soft, long-travel spring: its face rests WIPER_EXTENSION beyond the tcp.
    # Holding the tcp on a surface with a normal stiffness K_n then gives the series-spring
    # force F = ext K_n k / (K_n + k) and a compression of ext K_n / (K_n + k): with the sample
    # data's K_n = 150 N/m about 4 N and 1.2 cm, so that mm-level tracking errors keep contact.
    flange.mass, flange.explicitinertial = 0.4, True
    flange.ipos, flange.inertia = np.array([0, 0, 0.04]), np.array([6e-4, 6e-4, 3e-4])
    g = flange.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size = np.array([0.02, 0.04, 0])
    g.pos = np.array([0.0, 0.0, 0.04])
    g.rgba = np.array([0.92, 0.92, 0.95, 1.0])
    g.contype, g.conaffinity, g.mass = ROBOT_GROUP, 0, 0.0
    tcp_z = 0.1
    pad_body = flange.add_body()
    pad_body.name = f"{prefix}wiper"
    pad_body.pos = np.array([0.0, 0.0, tcp_z + WIPER_EXTENSION - 0.02])
    pad_body.mass, pad_body.inertia, pad_body.explicitinertial = 0.05, np.array([1e-5, 1e-5, 1e-5]), True
    j = pad_body.add_joint()
    j.name = f"{prefix}wiper_spring"
    j.type = mujoco.mjtJoint.mjJNT_SLIDE
    j.axis = np.array([0.0, 0.0, 1.0])
    j.range = np.array([-WIPER_TRAVEL, 0.0])
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.stiffness = np.array([WIPER_STIFFNESS, 0.0, 0.0])
    j.springref = 0.0
    j.damping = np.array([10.0, 0.0, 0.0])
    pad = pad_body.add_geom()
    pad.name = f"{prefix}wiper_pad"
    pad.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    pad.size = np.array([WIPER_PAD_RADIUS, WIPER_PAD_HALF_HEIGHT, 0])
    pad.pos = np.array([0.0, 0.0, 0.01])
    pad.rgba = np.array([0.2, 0.5, 0.9, 1.0])
    pad.friction = np.array([0.3, 0.005, 0.0001])
    pad.contype, pad.conaffinity, pad.mass = ROBOT_GROUP, 0, 0.0
    s = flange.add_site()
    s.name = f"{prefix}tcp"
    s.pos = np.array([0.0, 0.0, tcp_z])


def _add_ring(flange, prefix, ring_radius, ring_stiffness):
    """The dressing task's sleeve: a ring of capsules beside the hand, tilting against a spring unless rigid."""
    flange.mass, flange.explicitinertial = 0.5, True
    flange.ipos, flange.inertia = np.array([0, 0, 0.05]), np.array([2e-3, 2e-3, 2e-3])
    # Holder: down the tool axis, then sideways (+tool y) to the ring's rim, so that the ring hangs
    # beside the hand: the flange stays 0.13 m closer to the robot than the sleeve (reach).
    for p0, p1 in (((0.0, 0.0, 0.0), (0.0, 0.0, 0.1)), ((0.0, 0.0, 0.1), (0.0, 0.03, 0.1))):
        _add_capsule(flange, p0, p1, 0.012, np.array([0.92, 0.92, 0.95, 1.0]), collide=True)
    ring = flange.add_body()
    ring.name = f"{prefix}ring"
    # ring in the tool y-z plane (normal = tool x: the arm passes through it along tool x)
    ring.pos = np.array([0.0, ring_radius + 0.03, 0.1])
    ring.mass, ring.inertia, ring.explicitinertial = 0.05, np.array([3e-4, 1.5e-4, 1.5e-4]), True
    if ring_stiffness is not None:
        # A sleeve yields: the ring may tilt its plane (about tool y and z through its centre)
        # against a torsional spring, so that contact with the arm turns it instead of jamming.
        for axis in ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)):
            j = ring.add_joint()
            j.name = f"{prefix}ring_tilt_{'z' if axis[2] else 'y'}"
            j.type = mujoco.mjtJoint.mjJNT_HINGE
            j.axis = np.array(axis)
            j.range = np.array([-1.0, 1.0])
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            j.stiffness = np.array([ring_stiffness, 0.0, 0.0])
            j.damping = np.array([0.05 * ring_stiffness, 0.0, 0.0])
            j.armature = 1e-3
    tcp = flange.add_site()
    tcp.name = f"{prefix}tcp"
    tcp.pos = ring.pos.copy()
    n = 16
    ang = np.linspace(0, 2 * np.pi, n + 1)
    pts = np.column_stack([np.zeros(n + 1), ring_radius * np.cos(ang), ring_radius * np.sin(ang)])
    for k in range(n):
        c = _add_capsule(ring, pts[k], pts[k + 1], 0.008, np.array([0.9, 0.4, 0.2, 1.0]), collide=True)
        c.name = f"{prefix}ring{k}"

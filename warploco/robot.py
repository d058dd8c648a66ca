"""Unitree H1 description: one parameter table, from which the MJCF (`mujoco.MjSpec`) and the
physics USD (`warploco.robot_usd`) are generated.

The numbers are Unitree's published kinematics and dynamics (the same as MuJoCo Menagerie's
``unitree_h1``); PD gains and the default pose are the legged_gym / unitree_rl_gym H1 values.
Units: metres, kilograms, radians, newton-metres, seconds. Quaternions are (w, x, y, z).

Orders used everywhere in warploco:

- joints / actuators / action entries: :data:`JOINT_NAMES` (10 leg, 1 torso, 8 arm);
- end effectors (motion library ``body_pos``, observations, rewards): :data:`END_EFFECTOR_SITES`
  = left hand, right hand, left foot, right foot.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class GeomType(enum.Enum):
    """Collision primitive kinds used by the H1 (all are MuJoCo and UsdGeom primitives)."""

    SPHERE = "sphere"
    CAPSULE = "capsule"
    CYLINDER = "cylinder"
    BOX = "box"


@dataclass(frozen=True, kw_only=True)
class Inertial:
    """Mass properties of a body, in the body frame."""

    pos: Vec3
    """Centre of mass [m]."""
    quat: Quat
    """Orientation of the principal axes (w, x, y, z)."""
    mass: float
    """Mass [kg]."""
    diaginertia: Vec3
    """Principal moments of inertia [kg m^2]."""


@dataclass(frozen=True, kw_only=True)
class Geom:
    """A collision primitive (also drawn: the H1 here has no visual meshes).

    Either ``fromto`` (capsule, cylinder: segment end points in the body frame [m]) or
    ``pos``/``quat`` is given. ``size``: sphere ``(r,)``; capsule/cylinder ``(r,)`` with
    ``fromto`` or ``(r, half_length)`` with ``pos``/``quat``; box half extents ``(x, y, z)``.
    """

    type: GeomType
    size: tuple[float, ...]
    pos: Vec3 = (0.0, 0.0, 0.0)
    quat: Quat = (1.0, 0.0, 0.0, 0.0)
    fromto: tuple[float, float, float, float, float, float] | None = None
    name: str = ""

    def frame(self) -> tuple[Vec3, Quat, tuple[float, ...]]:
        """Canonical ``(pos, quat, size)`` in the body frame; the primitive's axis is local z.

        For ``fromto`` geoms this is MuJoCo's own conversion (mid point, z along the segment,
        size ``(r, half_length)``), so MJCF and USD describe the same solid.
        """
        if self.fromto is None:
            return self.pos, _normalized(self.quat), self.size
        a = np.asarray(self.fromto[:3], dtype=np.float64)
        b = np.asarray(self.fromto[3:], dtype=np.float64)
        mid = 0.5 * (a + b)
        half = 0.5 * float(np.linalg.norm(b - a))
        quat = _quat_z_to_vec(b - a)
        return tuple(mid.tolist()), quat, (self.size[0], half)


@dataclass(frozen=True, kw_only=True)
class Joint:
    """An actuated hinge joint, with its motor and PD parameters."""

    name: str
    axis: Vec3
    """Rotation axis in the child body frame."""
    range: tuple[float, float]
    """Position limits (lower, upper) [rad]."""
    torque_limit: float
    """Motor torque limit, symmetric [N m]."""
    kp: float
    """PD stiffness [N m / rad]."""
    kd: float
    """PD damping [N m s / rad]."""
    default_pos: float = 0.0
    """Default standing angle [rad]."""


@dataclass(frozen=True, kw_only=True)
class Site:
    """A named point of interest in a body frame [m]."""

    name: str
    pos: Vec3


@dataclass(frozen=True, kw_only=True)
class Body:
    """A rigid link. ``joint`` is None for the floating base (the root)."""

    name: str
    parent: str | None
    pos: Vec3
    """Offset from the parent frame [m] (root: position at the fact sheet's zero pose)."""
    inertial: Inertial
    quat: Quat = (1.0, 0.0, 0.0, 0.0)
    joint: Joint | None = None
    geoms: tuple[Geom, ...] = ()
    sites: tuple[Site, ...] = ()
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    """Display colour of the body's geoms."""


@dataclass(frozen=True, kw_only=True)
class RobotDescription:
    """The whole robot: a tree of bodies in parent-before-child order, plus global settings.

    Construction validates the table and raises ``ValueError`` naming the offending item.
    """

    name: str
    bodies: tuple[Body, ...]
    contact_excludes: tuple[tuple[str, str], ...] = ()
    """Body pairs whose geoms never collide (parent/child pairs are excluded by MuJoCo)."""
    joint_damping: float = 1.0
    """Passive joint damping [N m s / rad] (MuJoCo joint ``damping``)."""
    joint_armature: float = 0.1
    """Reflected rotor inertia [kg m^2] (MuJoCo joint ``armature``)."""
    friction: Vec3 = (1.0, 0.005, 0.0001)
    """Geom friction (sliding, torsional, rolling), MuJoCo's default."""
    timestep: float = 0.005
    """Physics step [s]."""
    root_joint_name: str = "floating_base"

    def __post_init__(self) -> None:
        _validate(self)

    @functools.cached_property
    def joints(self) -> tuple[Joint, ...]:
        """Actuated joints in tree order (= actuator and action order)."""
        return tuple(b.joint for b in self.bodies if b.joint is not None)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    @property
    def site_names(self) -> tuple[str, ...]:
        return tuple(s.name for b in self.bodies for s in b.sites)

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @property
    def total_mass(self) -> float:
        """Sum of body masses [kg]."""
        return float(sum(b.inertial.mass for b in self.bodies))

    def joint_array(self, attr: str) -> np.ndarray:
        """A per-joint attribute as a float64 array. Shape: (num_joints,) or (num_joints, 2)."""
        return np.asarray([getattr(j, attr) for j in self.joints], dtype=np.float64)

    @property
    def default_joint_pos(self) -> np.ndarray:
        """Default standing pose [rad]. Shape: (num_joints,)."""
        return self.joint_array("default_pos")

    def replace(self, **changes) -> RobotDescription:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------------
# Validation


def _validate(desc: RobotDescription) -> None:
    seen: set[str] = set()
    joint_names: set[str] = set()
    site_names: set[str] = set()
    if not desc.bodies:
        raise ValueError(f"robot {desc.name!r}: no bodies")
    for i, body in enumerate(desc.bodies):
        where = f"body {body.name!r}"
        if not body.name:
            raise ValueError(f"body #{i}: empty name")
        if body.name in seen:
            raise ValueError(f"{where}: duplicated body name")
        if i == 0:
            if body.parent is not None or body.joint is not None:
                raise ValueError(f"{where}: the first body is the floating root (no parent, no joint)")
        else:
            if body.parent not in seen:
                raise ValueError(f"{where}: parent {body.parent!r} is not an earlier body")
            if body.joint is None:
                raise ValueError(f"{where}: every non-root body needs a hinge joint")
        seen.add(body.name)
        _check_finite(where, body.pos, "pos")
        _check_quat(where, body.quat, "quat")
        inert = body.inertial
        if not (math.isfinite(inert.mass) and inert.mass > 0.0):
            raise ValueError(f"{where}: inertial mass {inert.mass} must be a finite number > 0 kg")
        _check_finite(where, inert.pos, "inertial pos")
        _check_quat(where, inert.quat, "inertial quat")
        d = inert.diaginertia
        if len(d) != 3 or not all(math.isfinite(x) and x > 0.0 for x in d):
            raise ValueError(f"{where}: diaginertia {d} must be three finite numbers > 0")
        if d[0] + d[1] < d[2] * (1 - 1e-9) or d[1] + d[2] < d[0] * (1 - 1e-9) or d[0] + d[2] < d[1] * (1 - 1e-9):
            raise ValueError(f"{where}: diaginertia {d} violates the triangle inequality")
        if body.joint is not None:
            j = body.joint
            jw = f"joint {j.name!r} (body {body.name!r})"
            if j.name in joint_names:
                raise ValueError(f"{jw}: duplicated joint name")
            joint_names.add(j.name)
            lo, hi = j.range
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"{jw}: range {j.range} must be finite")
            if lo > hi:
                raise ValueError(f"{jw}: range lower {lo} > upper {hi}")
            if not lo <= j.default_pos <= hi:
                raise ValueError(f"{jw}: default_pos {j.default_pos} outside range {j.range}")
            n = math.sqrt(sum(a * a for a in j.axis))
            if not math.isfinite(n) or n < 1e-9:
                raise ValueError(f"{jw}: axis {j.axis} must be a non-zero vector")
            for name in ("torque_limit", "kp", "kd"):
                v = getattr(j, name)
                if not (math.isfinite(v) and v >= 0.0):
                    raise ValueError(f"{jw}: {name} {v} must be finite and >= 0")
            if j.torque_limit <= 0.0:
                raise ValueError(f"{jw}: torque_limit {j.torque_limit} must be > 0")
        for k, g in enumerate(body.geoms):
            gw = f"{where} geom #{k}{' ' + repr(g.name) if g.name else ''}"
            need = {GeomType.SPHERE: 1, GeomType.BOX: 3}.get(g.type, 1 if g.fromto is not None else 2)
            if len(g.size) != need or not all(math.isfinite(s) and s > 0 for s in g.size):
                raise ValueError(f"{gw}: size {g.size} must be {need} finite numbers > 0 for a {g.type.value}")
            if g.fromto is not None and g.type not in (GeomType.CAPSULE, GeomType.CYLINDER):
                raise ValueError(f"{gw}: fromto is only for capsules and cylinders")
            _check_quat(gw, g.quat, "quat")
        for s in body.sites:
            if s.name in site_names:
                raise ValueError(f"site {s.name!r} (body {body.name!r}): duplicated site name")
            site_names.add(s.name)
    for a, b in desc.contact_excludes:
        for n in (a, b):
            if n not in seen:
                raise ValueError(f"contact exclude ({a!r}, {b!r}): unknown body {n!r}")
    if not (math.isfinite(desc.timestep) and desc.timestep > 0):
        raise ValueError(f"timestep {desc.timestep} must be > 0 s")
    if desc.joint_damping < 0 or desc.joint_armature < 0:
        raise ValueError("joint_damping and joint_armature must be >= 0")


def _check_finite(where: str, v, what: str) -> None:
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"{where}: {what} {v} must be finite")


def _check_quat(where: str, q, what: str) -> None:
    if len(q) != 4 or not all(math.isfinite(x) for x in q) or math.sqrt(sum(x * x for x in q)) < 1e-9:
        raise ValueError(f"{where}: {what} {q} must be a finite non-zero quaternion (w, x, y, z)")


def _normalized(q) -> Quat:
    n = math.sqrt(sum(x * x for x in q))
    return tuple(float(x) / n for x in q)


def _quat_z_to_vec(v: np.ndarray) -> Quat:
    """Minimal rotation taking +z to ``v`` (MuJoCo's ``mju_quatZ2Vec``)."""
    v = v / np.linalg.norm(v)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, v)
    s = float(np.linalg.norm(axis))
    if s < 1e-10:
        return (1.0, 0.0, 0.0, 0.0) if v[2] > 0 else (0.0, 1.0, 0.0, 0.0)
    axis /= s
    ang = math.atan2(s, float(v[2]))
    h = 0.5 * ang
    return (math.cos(h), *(float(x) * math.sin(h) for x in axis))


# --------------------------------------------------------------------------------------------
# The H1 table (Unitree's numbers; see shared/reference/h1_facts.xml)

_HIP = dict(kp=150.0, kd=2.0)
_KNEE = dict(kp=200.0, kd=4.0)
_ANKLE = dict(kp=40.0, kd=2.0)
_TORSO = dict(kp=300.0, kd=6.0)
_SHOULDER = dict(kp=150.0, kd=2.0)
_ELBOW = dict(kp=100.0, kd=2.0)

FOOT_CAPSULE_RADIUS = 0.014
_LEG_RGBA = (0.35, 0.38, 0.42, 1.0)
_ARM_RGBA = (0.55, 0.58, 0.62, 1.0)
_TORSO_RGBA = (0.8, 0.8, 0.82, 1.0)


def _leg(side: str) -> tuple[Body, ...]:
    s = 1.0 if side == "left" else -1.0
    n = f"{side}_"
    cap = functools.partial(Geom, type=GeomType.CAPSULE)
    foot = functools.partial(Geom, type=GeomType.CAPSULE, size=(FOOT_CAPSULE_RADIUS,))
    if side == "left":
        iq = {
            "hip_yaw": (0.69699, 0.219193, 0.233287, 0.641667),
            "hip_roll": (0.0438242, 0.70721, -0.0729075, 0.701867),
            "hip_pitch": (0.979828, 0.0513522, -0.0169854, -0.192382),
            "knee": (0.626132, -0.034227, -0.0416277, 0.777852),
            "ankle": (0.489101, 0.503197, 0.565782, 0.432972),
        }
    else:
        iq = {
            "hip_yaw": (0.641667, 0.233287, 0.219193, 0.69699),
            "hip_roll": (-0.0438242, 0.70721, 0.0729075, 0.701867),
            "hip_pitch": (0.979828, -0.0513522, -0.0169854, 0.192382),
            "knee": (0.777852, -0.0416277, -0.034227, 0.626132),
            "ankle": (0.432972, 0.565782, 0.503197, 0.489101),
        }
    return (
        Body(
            name=n + "hip_yaw_link",
            parent="pelvis",
            pos=(0.0, s * 0.0875, -0.1742),
            inertial=Inertial(
                pos=(-0.04923, s * 0.0001, 0.0072),
                quat=iq["hip_yaw"],
                mass=2.244,
                diaginertia=(0.00304494, 0.00296885, 0.00189201),
            ),
            joint=Joint(name=n + "hip_yaw", axis=(0, 0, 1), range=(-0.43, 0.43), torque_limit=200.0, **_HIP),
            geoms=(
                Geom(type=GeomType.CYLINDER, size=(0.06, 0.035), pos=(-0.067, 0, 0), quat=(0.707123, 0, 0.70709, 0)),
            ),
            rgba=_LEG_RGBA,
        ),
        Body(
            name=n + "hip_roll_link",
            parent=n + "hip_yaw_link",
            pos=(0.039468, 0.0, 0.0),
            inertial=Inertial(
                pos=(-0.0058, s * -0.00319, -9e-05),
                quat=iq["hip_roll"],
                mass=2.232,
                diaginertia=(0.00243264, 0.00225325, 0.00205492),
            ),
            joint=Joint(name=n + "hip_roll", axis=(1, 0, 0), range=(-0.43, 0.43), torque_limit=200.0, **_HIP),
            geoms=(Geom(type=GeomType.CYLINDER, size=(0.05, 0.03), pos=(0, s * -0.02, 0), quat=(1.0, 1.0, 0.0, 0.0)),),
            rgba=_LEG_RGBA,
        ),
        Body(
            name=n + "hip_pitch_link",
            parent=n + "hip_roll_link",
            pos=(0.0, s * 0.11536, 0.0),
            inertial=Inertial(
                pos=(0.00746, s * -0.02346, -0.08193),
                quat=iq["hip_pitch"],
                mass=4.152,
                diaginertia=(0.0829503, 0.0821457, 0.00510909),
            ),
            joint=Joint(
                name=n + "hip_pitch", axis=(0, 1, 0), range=(-1.57, 1.57), torque_limit=200.0, default_pos=-0.1, **_HIP
            ),
            geoms=(
                cap(size=(0.03,), fromto=(0.02, 0, -0.4, -0.02, 0, 0.02)),
                cap(size=(0.03,), fromto=(0.02, 0, -0.4, 0.02, 0, 0.02)),
                Geom(type=GeomType.CYLINDER, size=(0.05, 0.02), pos=(0, s * -0.07, 0), quat=(1.0, 1.0, 0.0, 0.0)),
            ),
            rgba=_LEG_RGBA,
        ),
        Body(
            name=n + "knee_link",
            parent=n + "hip_pitch_link",
            pos=(0.0, 0.0, -0.4),
            inertial=Inertial(
                pos=(-0.00136, s * -0.00512, -0.1384),
                quat=iq["knee"],
                mass=1.721,
                diaginertia=(0.0125237, 0.0123104, 0.0019428),
            ),
            joint=Joint(
                name=n + "knee", axis=(0, 1, 0), range=(-0.26, 2.05), torque_limit=300.0, default_pos=0.3, **_KNEE
            ),
            geoms=(
                cap(size=(0.025,), fromto=(0.02, 0, -0.4, 0.02, 0, 0)),
                Geom(type=GeomType.SPHERE, size=(0.05,), pos=(0, 0, -0.115)),
            ),
            rgba=_LEG_RGBA,
        ),
        Body(
            name=n + "ankle_link",
            parent=n + "knee_link",
            pos=(0.0, 0.0, -0.4),
            inertial=Inertial(
                pos=(0.06722, s * 0.00015, -0.04497),
                quat=iq["ankle"],
                mass=0.446,
                diaginertia=(0.00220848, 0.00218961, 0.000214202),
            ),
            joint=Joint(
                name=n + "ankle", axis=(0, 1, 0), range=(-0.87, 0.52), torque_limit=40.0, default_pos=-0.2, **_ANKLE
            ),
            geoms=(
                foot(fromto=(-0.035, 0, -0.056, 0.02, 0, -0.045)),
                foot(fromto=(0.02, 0, -0.045, 0.115, 0, -0.056)),
                foot(fromto=(0.14, -0.03, -0.056, 0.14, 0.03, -0.056)),
            ),
            sites=(Site(name=n + "foot", pos=(0.05, 0.0, -0.056)),),
            rgba=_LEG_RGBA,
        ),
    )


def _arm(side: str) -> tuple[Body, ...]:
    s = 1.0 if side == "left" else -1.0
    n = f"{side}_"
    if side == "left":
        iq = {
            "pitch": (0.814858, 0.579236, -0.0201072, -0.00936488),
            "roll": (0.732491, 0.00917179, 0.0766656, 0.676384),
            "yaw": (0.703042, -0.0331229, -0.0473362, 0.708798),
            "elbow": (0.0765232, 0.720327, 0.0853116, 0.684102),
        }
        roll_range, yaw_range = (-0.34, 3.11), (-1.3, 4.45)
    else:
        iq = {
            "pitch": (0.579236, 0.814858, 0.00936488, 0.0201072),
            "roll": (0.676384, 0.0766656, 0.00917179, 0.732491),
            "yaw": (0.708798, -0.0473362, -0.0331229, 0.703042),
            "elbow": (-0.0765232, 0.720327, -0.0853116, 0.684102),
        }
        roll_range, yaw_range = (-3.11, 0.34), (-4.45, 1.3)
    return (
        Body(
            name=n + "shoulder_pitch_link",
            parent="torso_link",
            pos=(0.0055, s * 0.15535, 0.42999),
            quat=(0.976296, s * 0.216438, 0.0, 0.0),
            inertial=Inertial(
                pos=(0.005045, s * 0.053657, -0.015715),
                quat=iq["pitch"],
                mass=1.033,
                diaginertia=(0.00129936, 0.000987113, 0.000858198),
            ),
            joint=Joint(name=n + "shoulder_pitch", axis=(0, 1, 0), range=(-2.87, 2.87), torque_limit=40.0, **_SHOULDER),
            rgba=_ARM_RGBA,
        ),
        Body(
            name=n + "shoulder_roll_link",
            parent=n + "shoulder_pitch_link",
            pos=(-0.0055, s * 0.0565, -0.0165),
            quat=(0.976296, s * -0.216438, 0.0, 0.0),
            inertial=Inertial(
                pos=(0.000679, s * 0.00115, -0.094076),
                quat=iq["roll"],
                mass=0.793,
                diaginertia=(0.00170388, 0.00158256, 0.00100336),
            ),
            joint=Joint(name=n + "shoulder_roll", axis=(1, 0, 0), range=roll_range, torque_limit=40.0, **_SHOULDER),
            geoms=(
                Geom(
                    type=GeomType.CAPSULE,
                    size=(0.04,),
                    fromto=(0, s * 0.01, 0.008, 0, s * -0.07, -0.02),
                    name=n + "shoulder",
                ),
            ),
            rgba=_ARM_RGBA,
        ),
        Body(
            name=n + "shoulder_yaw_link",
            parent=n + "shoulder_roll_link",
            pos=(0.0, 0.0, -0.1343),
            inertial=Inertial(
                pos=(0.01365, s * 0.002767, -0.16266),
                quat=iq["yaw"],
                mass=0.839,
                diaginertia=(0.00408038, 0.00370367, 0.000622687),
            ),
            joint=Joint(name=n + "shoulder_yaw", axis=(0, 0, 1), range=yaw_range, torque_limit=18.0, **_SHOULDER),
            geoms=(Geom(type=GeomType.CAPSULE, size=(0.03,), fromto=(0, 0, 0.15, 0, 0, -0.2)),),
            rgba=_ARM_RGBA,
        ),
        Body(
            name=n + "elbow_link",
            parent=n + "shoulder_yaw_link",
            pos=(0.0185, 0.0, -0.198),
            inertial=Inertial(
                pos=(0.15908, s * -0.000144, -0.015776),
                quat=iq["elbow"],
                mass=0.669,
                diaginertia=(0.00601829, 0.00600579, 0.000408305),
            ),
            joint=Joint(name=n + "elbow", axis=(0, 1, 0), range=(-1.25, 2.61), torque_limit=18.0, **_ELBOW),
            geoms=(
                Geom(type=GeomType.CAPSULE, size=(0.025,), fromto=(0, 0, 0, 0.28, 0, -0.015)),
                Geom(type=GeomType.SPHERE, size=(0.033,), pos=(0.28, 0, -0.015)),
            ),
            sites=(Site(name=n + "hand", pos=(0.28, 0.0, -0.015)),),
            rgba=_ARM_RGBA,
        ),
    )


def _h1_bodies() -> tuple[Body, ...]:
    pelvis = Body(
        name="pelvis",
        parent=None,
        pos=(0.0, 0.0, 1.06),
        inertial=Inertial(
            pos=(-0.0002, 4e-05, -0.04522),
            quat=(0.498303, 0.499454, -0.500496, 0.501741),
            mass=5.39,
            diaginertia=(0.0490211, 0.0445821, 0.00824619),
        ),
        rgba=_TORSO_RGBA,
    )
    torso = Body(
        name="torso_link",
        parent="pelvis",
        pos=(0.0, 0.0, 0.0),
        inertial=Inertial(
            pos=(0.000489, 0.002797, 0.20484),
            quat=(0.999989, -0.00130808, -0.00282289, -0.00349105),
            mass=17.789,
            diaginertia=(0.487315, 0.409628, 0.127837),
        ),
        joint=Joint(name="torso", axis=(0, 0, 1), range=(-2.35, 2.35), torque_limit=200.0, **_TORSO),
        geoms=(
            Geom(type=GeomType.CAPSULE, size=(0.06,), fromto=(0.05, 0, 0.68, 0.05, 0, 0.6), name="head"),
            Geom(type=GeomType.SPHERE, size=(0.073,), pos=(0.045, 0, 0.68), name="helmet"),
            Geom(type=GeomType.BOX, size=(0.07, 0.1, 0.22), pos=(0, 0, 0.25), name="torso"),
            Geom(type=GeomType.CAPSULE, size=(0.05,), fromto=(0, -0.1, -0.05, 0, 0.1, -0.05), name="hip"),
        ),
        sites=(Site(name="imu", pos=(-0.04452, -0.01891, 0.27756)),),
        rgba=_TORSO_RGBA,
    )
    return (pelvis, *_leg("left"), *_leg("right"), torso, *_arm("left"), *_arm("right"))


H1 = RobotDescription(
    name="h1",
    bodies=_h1_bodies(),
    contact_excludes=(("torso_link", "left_shoulder_roll_link"), ("torso_link", "right_shoulder_roll_link")),
)
"""The Unitree H1 as warploco models it."""

JOINT_NAMES: tuple[str, ...] = H1.joint_names
NUM_JOINTS: int = len(JOINT_NAMES)
HAND_SITES: tuple[str, str] = ("left_hand", "right_hand")
FOOT_SITES: tuple[str, str] = ("left_foot", "right_foot")
END_EFFECTOR_SITES: tuple[str, str, str, str] = (*HAND_SITES, *FOOT_SITES)
IMU_SITE = "imu"
ROOT_BODY = "pelvis"
TORSO_BODY = "torso_link"
FLOOR_GEOM = "floor"
FOOT_BODIES: tuple[str, str] = ("left_ankle_link", "right_ankle_link")
"""Bodies whose geoms count as the feet (contacts, air time, slip)."""
LEG_COLLISION_LINKS: tuple[str, str] = ("knee_link", "ankle_link")
"""Per-side link suffixes that collide with the other leg when ``SpecOptions.leg_collisions`` is on."""


# --------------------------------------------------------------------------------------------
# MJCF


@dataclass(frozen=True, kw_only=True)
class SpecOptions:
    """How :func:`build_spec` turns the table into an MJCF model."""

    scene: bool = False
    """Add a floor, lights and a sky (the simulation scene); otherwise the robot alone."""
    self_collisions: bool = True
    """Let robot geoms collide with each other (as the fact sheet does). Robot-floor contacts are
    always on."""
    leg_collisions: bool = False
    """With ``self_collisions`` off: still let the shins and feet (knee and ankle links) of one leg
    collide with those of the other leg (crossing legs), and nothing else among robot geoms."""
    standing: bool = True
    """Place the root at the standing height over the floor (default pose, soles touching);
    otherwise at the fact sheet's 1.06 m."""
    extra_excludes: tuple[tuple[str, str], ...] = field(default_factory=tuple)


def build_spec(desc: RobotDescription = H1, options: SpecOptions = SpecOptions()) -> mujoco.MjSpec:  # noqa: F821
    """Build the MuJoCo model specification of ``desc``.

    The model has one free joint (the root, named ``desc.root_joint_name``), one hinge per table
    joint, one ``motor`` actuator per joint (gear 1, ``ctrlrange`` = torque limit: the control is
    a torque [N m]), the table's sites, and a keyframe ``stand`` (default pose at standing height).
    """
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = desc.name + ("_scene" if options.scene else "")
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = desc.timestep
    root_z = standing_height(desc) if options.standing else desc.bodies[0].pos[2]

    # Robot geoms: contype 1 collides with the floor (contype 1, conaffinity 1). Without self
    # collisions robot geoms get contype 2 / conaffinity 1: (2&1)|(2&1) = 0 between robot geoms,
    # (2&1)|(1&1) = 1 with the floor.
    # Leg collisions only: left shin/foot geoms get contype 2|4 / conaffinity 1|8, right ones
    # 2|8 / 1|4: left-right pairs collide ((4&4)|(8&8)), same-side pairs and other robot geoms don't.
    contype, conaffinity = (1, 1) if options.self_collisions else (2, 1)
    leg_bits = {}
    if options.leg_collisions and not options.self_collisions:
        for side, (ct, ca) in (("left", (2 | 4, 1 | 8)), ("right", (2 | 8, 1 | 4))):
            for link in LEG_COLLISION_LINKS:
                leg_bits[f"{side}_{link}"] = (ct, ca)

    _add_robot(spec, desc, root_z=root_z, contype=contype, conaffinity=conaffinity, body_bits=leg_bits)

    for a, b in (*desc.contact_excludes, *options.extra_excludes):
        spec.add_exclude(bodyname1=a, bodyname2=b)
    for j in desc.joints:
        act = spec.add_actuator(name=j.name, target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-j.torque_limit, j.torque_limit]
    spec.add_key(name="stand", qpos=standing_qpos(desc).tolist())

    if options.scene:
        _add_scene(spec)
    return spec


def _add_robot(
    spec, desc: RobotDescription, *, root_z: float, contype: int, conaffinity: int, body_bits: dict | None = None
) -> None:
    """Add the bodies, joints, geoms and sites of ``desc`` to ``spec``, the root at height ``root_z`` [m].

    ``body_bits`` maps a body name to the (contype, conaffinity) of its geoms, overriding the default.
    """
    import mujoco

    body_bits = body_bits or {}

    handles = {}
    for body in desc.bodies:
        parent = spec.worldbody if body.parent is None else handles[body.parent]
        pos = list(body.pos)
        if body.parent is None:
            pos[2] = root_z
        b = parent.add_body(name=body.name, pos=pos, quat=list(body.quat))
        handles[body.name] = b
        b.explicitinertial = True
        b.mass = body.inertial.mass
        b.ipos = list(body.inertial.pos)
        b.iquat = list(body.inertial.quat)
        b.inertia = list(body.inertial.diaginertia)
        if body.joint is None:
            b.add_freejoint(name=desc.root_joint_name)
        else:
            j = body.joint
            b.add_joint(
                name=j.name,
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=list(j.axis),
                range=list(j.range),
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=desc.joint_damping,
                armature=desc.joint_armature,
            )
        ct, ca = body_bits.get(body.name, (contype, conaffinity))
        for k, g in enumerate(body.geoms):
            kw = dict(
                type=getattr(mujoco.mjtGeom, "mjGEOM_" + g.type.name),
                contype=ct,
                conaffinity=ca,
                friction=list(desc.friction),
                group=1,
                rgba=list(body.rgba),
                size=list(g.size) + [0.0] * (3 - len(g.size)),
            )
            if g.fromto is not None:
                kw["fromto"] = list(g.fromto)
            else:
                kw["pos"], kw["quat"] = list(g.pos), list(g.quat)
            b.add_geom(name=g.name or f"{body.name}_geom{k}", **kw)
        for s in body.sites:
            # sphere site: radius 0.01 m; the unused sizes are MuJoCo's defaults
            b.add_site(name=s.name, pos=list(s.pos), size=[0.01, 0.005, 0.005], group=4)


def _add_scene(spec) -> None:
    import mujoco

    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.visual.global_.azimuth = 160
    spec.visual.global_.elevation = -20
    spec.add_texture(
        name="skybox",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.3, 0.5, 0.7],
        rgb2=[0.0, 0.0, 0.0],
        width=512,
        height=3072,
    )
    spec.add_texture(
        name="groundplane",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        mark=mujoco.mjtMark.mjMARK_EDGE,
        rgb1=[0.2, 0.3, 0.4],
        rgb2=[0.1, 0.2, 0.3],
        markrgb=[0.8, 0.8, 0.8],
        width=300,
        height=300,
    )
    mat = spec.add_material(name="groundplane", texrepeat=[5, 5], reflectance=0.2, texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "groundplane"
    spec.worldbody.add_light(name="sun", pos=[0, 0, 3.5], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.worldbody.add_light(name="spot", pos=[0, -2, 4], dir=[0, 0.4, -1], cutoff=60)
    spec.worldbody.add_geom(
        name=FLOOR_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        material="groundplane",
        contype=1,
        conaffinity=1,
        group=0,
    )


def standing_qpos(desc: RobotDescription = H1) -> np.ndarray:
    """Free-joint + joint positions of the default standing state. Shape: (7 + num_joints,)."""
    q = np.zeros(7 + desc.num_joints)
    q[2] = standing_height(desc)
    q[3] = 1.0
    q[7:] = desc.default_joint_pos
    return q


@functools.cache
def standing_height(desc: RobotDescription = H1) -> float:
    """Root height [m] at which the lowest geom point touches z = 0 in the default pose."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    _add_robot(spec, desc, root_z=0.0, contype=1, conaffinity=1)
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0
    d.qpos[3] = 1.0
    d.qpos[7:] = desc.default_joint_pos
    mujoco.mj_kinematics(m, d)
    # Rounded up to 10 um: the soles clear the floor by < 10 um, and the height has 6 significant
    # digits, so the MJCF text (which MuJoCo writes with 6 digits) holds it exactly.
    return math.ceil(-float(lowest_geom_point(m, d)) * 1e5) / 1e5


def geom_lowest_z(geom_type: np.ndarray, size: np.ndarray, center_z: np.ndarray, axis_z: np.ndarray) -> np.ndarray:
    """Lowest world z [m] of sphere, capsule, cylinder and box primitives (MuJoCo conventions).

    Args:
        geom_type: (G,) ``mujoco.mjtGeom`` values.
        size: (G, 3) MuJoCo geom sizes [m].
        center_z: (..., G) world z of the geom centres [m].
        axis_z: (..., G, 3) world z component of each local axis (row 2 of the geom's rotation).

    Returns: (..., G). Raises ``ValueError`` for any other primitive type.
    """
    import mujoco

    t, s = np.asarray(geom_type), np.asarray(size)
    is_ = {k: t == getattr(mujoco.mjtGeom, f"mjGEOM_{k}") for k in ("SPHERE", "CAPSULE", "CYLINDER", "BOX")}
    if not np.logical_or.reduce(list(is_.values())).all():
        raise ValueError(
            f"lowest point: unsupported geom types {sorted(set(t.tolist()))}; expected sphere/capsule/cylinder/box"
        )
    cz = np.abs(axis_z[..., 2])
    drop = np.where(is_["SPHERE"], s[:, 0], 0.0)
    drop = drop + np.where(is_["CAPSULE"], s[:, 1] * cz + s[:, 0], 0.0)
    drop = drop + np.where(is_["CYLINDER"], s[:, 1] * cz + s[:, 0] * np.sqrt(np.maximum(0.0, 1.0 - cz**2)), 0.0)
    drop = drop + np.where(is_["BOX"], (np.abs(axis_z) * s).sum(-1), 0.0)
    return center_z - drop


def lowest_geom_point(m, d, geom_ids=None) -> float:
    """Lowest world z [m] of the given (default: all non-plane) geoms after kinematics."""
    import mujoco

    ids = np.arange(m.ngeom) if geom_ids is None else np.asarray(list(geom_ids), dtype=np.int64)
    ids = ids[m.geom_type[ids] != mujoco.mjtGeom.mjGEOM_PLANE]
    axis_z = d.geom_xmat[ids].reshape(-1, 3, 3)[:, 2, :]
    return float(geom_lowest_z(m.geom_type[ids], m.geom_size[ids], d.geom_xpos[ids, 2], axis_z).min())


def compile_model(desc: RobotDescription = H1, options: SpecOptions = SpecOptions()):
    """``build_spec(desc, options).compile()``: a C MuJoCo ``MjModel``."""
    return build_spec(desc, options).compile()

"""Physics USD of a :class:`~warploco.robot.RobotDescription`, written with usd-core (``pxr``).

The stage is what ``newton.ModelBuilder.add_usd`` (and any UsdPhysics reader) expects:

- stage metadata: ``metersPerUnit`` 1, ``kilogramsPerUnit`` 1, up axis Z, default prim ``/<name>``;
- ``/<name>``: an Xform with ``PhysicsArticulationRootAPI``; under it one Xform per body with
  ``PhysicsRigidBodyAPI`` + ``PhysicsMassAPI`` (mass [kg], centre of mass [m], principal moments
  [kg m^2] and principal axes, all in the body frame). The body prims are siblings (not nested),
  each placed at its world pose in the joint-zero configuration with the root where
  :func:`warploco.robot.build_spec` puts it (the standing height by default), so a body prim's
  transform equals MuJoCo's ``xpos``/``xquat`` at ``qpos0`` of the MJCF of the same table;
- collision primitives (``UsdGeom`` Sphere / Capsule / Cylinder / Cube, ``PhysicsCollisionAPI``,
  axis Z, a Cube of size 2 scaled by the half extents) as children of their body; they are the
  visuals too (``displayColor``); one physics material (friction) bound to every collider;
- sites as small guide-purpose Spheres with ``NewtonSiteAPI`` (newton imports them as sites);
- ``/<name>/joints/<joint>``: ``PhysicsRevoluteJoint`` per hinge (``body0`` parent, ``body1``
  child, limits in degrees; joint frame = child frame, turned so that its x is the axis when the
  axis is not +x/+y/+z), with an angular ``PhysicsDriveAPI``
  carrying the PD gains, the default angle as target and the torque limit as ``maxForce``, and
  ``NewtonJointAPI`` carrying passive damping and armature. The root has no joint (floating base);
- ``/physicsScene``: gravity 9.81 m/s^2 along -z, ``newton:timeStepsPerSecond`` = 1 / timestep.

Units in USD: angles in degrees, so angular drive gains are per degree: stiffness
``kp * pi / 180`` [N m / deg], damping ``kd * pi / 180`` [N m s / deg], and the same for the passive
``newton:damping``; newton divides by ``pi / 180`` on import and gets ``kp``/``kd`` back in
[N m / rad], [N m s / rad].

The text is deterministic: prims are authored in table order and no time stamps are written.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

from warploco import rotations as rot
from warploco.atomic import write_text_atomic
from warploco.robot import (
    H1,
    Geom,
    GeomType,
    Quat,
    RobotDescription,
    Vec3,
    _normalized,
    standing_height,
)

if TYPE_CHECKING:
    from pxr import Usd

GRAVITY = 9.81
"""Gravity magnitude [m/s^2] written to the physics scene."""
SITE_RADIUS = 0.01
"""Radius [m] of the sphere that marks a site (MuJoCo site size in the MJCF)."""
SCENE_PATH = "/physicsScene"
_DEG = math.pi / 180.0
_AXIS_TOKENS = {(1.0, 0.0, 0.0): "X", (0.0, 1.0, 0.0): "Y", (0.0, 0.0, 1.0): "Z"}
_RESERVED = ("materials", "joints")  # prims under the robot prim besides the bodies


# --------------------------------------------------------------------------------------------
# Rigid transforms (float64; quaternions (w, x, y, z); products from warploco.rotations)


def _tuple(x) -> tuple[float, ...]:
    return tuple(float(v) for v in x)


def _quat_x_to(axis: Vec3) -> Quat:
    """Minimal rotation taking +x to the unit vector ``axis``."""
    ax, ay, az = axis
    c = ax  # cos of the angle between +x and axis
    # rotation axis = x cross axis = (0, -az, ay)
    s = math.hypot(ay, az)
    if s < 1e-12:
        return (1.0, 0.0, 0.0, 0.0) if c > 0 else (0.0, 0.0, 0.0, 1.0)
    ang = math.atan2(s, c)
    h = 0.5 * ang
    return (math.cos(h), 0.0, -az / s * math.sin(h), ay / s * math.sin(h))


def root_position(desc: RobotDescription = H1, *, standing: bool = True) -> Vec3:
    """World position [m] of the root body: over the floor at the standing height (default pose,
    soles touching; as in :func:`warploco.robot.build_spec`) or the table's own position."""
    x, y, z = desc.bodies[0].pos
    return (x, y, standing_height(desc) if standing else z)


def body_world_poses(desc: RobotDescription = H1, *, standing: bool = True) -> dict[str, tuple[Vec3, Quat]]:
    """World ``(pos [m], quat (w, x, y, z))`` of every body at zero joint angles, in table order."""
    poses: dict[str, tuple[Vec3, Quat]] = {}
    for body in desc.bodies:
        q_local = _normalized(body.quat)
        if body.parent is None:
            poses[body.name] = (root_position(desc, standing=standing), q_local)
            continue
        pp, pq = poses[body.parent]
        r = rot.quat_rotate(pq, body.pos)
        poses[body.name] = ((pp[0] + r[0], pp[1] + r[1], pp[2] + r[2]), _normalized(_tuple(rot.quat_mul(pq, q_local))))
    return poses


# --------------------------------------------------------------------------------------------
# Stage


def _pxr():
    """Import pxr and register the Newton USD schemas (NewtonJointAPI, NewtonSiteAPI, ...)."""
    try:
        import newton_usd_schemas  # noqa: F401  (registers the schema plugin with pxr)
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade
    except ImportError as e:
        raise ImportError("writing the physics USD needs usd-core and newton-usd-schemas (pip install -e .)") from e
    return Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade


def _geom_name(body_name: str, k: int, g: Geom) -> str:
    return g.name or f"{body_name}_geom{k}"  # as in the MJCF


def _check_names(Sdf, desc: RobotDescription) -> None:
    """Every name that becomes a prim name must be a valid identifier, unique among its siblings."""

    def check(name: str, what: str) -> None:
        if not Sdf.Path.IsValidIdentifier(name):
            raise ValueError(f"{what} {name!r}: not a valid USD prim name (letters, digits, '_'; no leading digit)")

    check(desc.name, "robot")
    for body in desc.bodies:
        check(body.name, "body")
        if body.name in _RESERVED:
            raise ValueError(f"body {body.name!r}: name reserved for the {body.name!r} prim of the USD")
        children: set[str] = set()
        for what, name in [
            *(("geom", _geom_name(body.name, k, g)) for k, g in enumerate(body.geoms)),
            *(("site", s.name) for s in body.sites),
        ]:
            check(name, f"body {body.name!r} {what}")
            if name in children:
                raise ValueError(f"body {body.name!r} {what} {name!r}: another geom or site of the body has this name")
            children.add(name)
        if body.joint is not None:
            check(body.joint.name, "joint")


def _set_xform(UsdGeom, Gf, prim, pos: Vec3, quat: Quat, scale: Vec3 | None = None) -> None:
    xf = UsdGeom.Xformable(prim)
    xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*pos))
    w, x, y, z = _normalized(quat)
    xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(w, x, y, z))
    if scale is not None:
        xf.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*scale))


def _quatf(Gf, q: Quat):
    w, x, y, z = _normalized(q)
    return Gf.Quatf(w, Gf.Vec3f(x, y, z))


def _add_geom(pxr, stage, body_path: str, body_name: str, k: int, g: Geom, rgba, material) -> None:
    Gf, _, Usd, UsdGeom, UsdPhysics, UsdShade = pxr
    name = _geom_name(body_name, k, g)
    path = f"{body_path}/{name}"
    pos, quat, size = g.frame()
    if g.type is GeomType.SPHERE:
        gprim = UsdGeom.Sphere.Define(stage, path)
        gprim.CreateRadiusAttr(float(size[0]))
        scale = None
    elif g.type in (GeomType.CAPSULE, GeomType.CYLINDER):
        gprim = (UsdGeom.Capsule if g.type is GeomType.CAPSULE else UsdGeom.Cylinder).Define(stage, path)
        gprim.CreateRadiusAttr(float(size[0]))
        gprim.CreateHeightAttr(2.0 * float(size[1]))  # capsule: length of the cylindrical part
        gprim.CreateAxisAttr(UsdGeom.Tokens.z)
        scale = None
    elif g.type is GeomType.BOX:
        gprim = UsdGeom.Cube.Define(stage, path)
        gprim.CreateSizeAttr(2.0)
        scale = tuple(float(s) for s in size)
    else:  # pragma: no cover - GeomType is closed
        raise ValueError(f"body {body_name!r} geom {name!r}: unsupported type {g.type}")
    prim = gprim.GetPrim()
    _set_xform(UsdGeom, Gf, prim, tuple(float(p) for p in pos), quat, scale)
    gprim.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(gprim, Usd.TimeCode.Default()))
    gprim.CreateDisplayColorAttr([Gf.Vec3f(*rgba[:3])])
    gprim.CreateDisplayOpacityAttr([float(rgba[3])])
    UsdPhysics.CollisionAPI.Apply(prim)
    # bound on each collider: UsdPhysics' parser reads the collider's own physics binding
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")


def _add_joint(pxr, stage, desc: RobotDescription, body, joints_path: str, root_path: str) -> None:
    Gf, Sdf, _, _, UsdPhysics, _ = pxr
    j = body.joint
    n = math.sqrt(sum(a * a for a in j.axis))
    axis = tuple(float(a) / n for a in j.axis)
    token = _AXIS_TOKENS.get(axis)
    # The joint frame is the child frame, rotated (for a non-coordinate axis) so that its x is the axis.
    frame_rot = (1.0, 0.0, 0.0, 0.0) if token else _quat_x_to(axis)
    joint = UsdPhysics.RevoluteJoint.Define(stage, f"{joints_path}/{j.name}")
    joint.CreateAxisAttr(token or "X")
    joint.CreateBody0Rel().SetTargets([Sdf.Path(f"{root_path}/{body.parent}")])
    joint.CreateBody1Rel().SetTargets([Sdf.Path(f"{root_path}/{body.name}")])
    joint.CreateLocalPos0Attr(Gf.Vec3f(*body.pos))
    joint.CreateLocalRot0Attr(_quatf(Gf, _tuple(rot.quat_mul(_normalized(body.quat), frame_rot))))
    joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
    joint.CreateLocalRot1Attr(_quatf(Gf, frame_rot))
    joint.CreateLowerLimitAttr(math.degrees(j.range[0]))
    joint.CreateUpperLimitAttr(math.degrees(j.range[1]))
    prim = joint.GetPrim()
    drive = UsdPhysics.DriveAPI.Apply(prim, UsdPhysics.Tokens.angular)
    drive.CreateTypeAttr(UsdPhysics.Tokens.force)
    drive.CreateStiffnessAttr(j.kp * _DEG)  # [N m / deg]
    drive.CreateDampingAttr(j.kd * _DEG)  # [N m s / deg]
    drive.CreateTargetPositionAttr(math.degrees(j.default_pos))
    drive.CreateMaxForceAttr(j.torque_limit)  # [N m]
    prim.ApplyAPI("NewtonJointAPI")
    prim.CreateAttribute("newton:armature", Sdf.ValueTypeNames.Float).Set(desc.joint_armature)  # [kg m^2]
    prim.CreateAttribute("newton:damping", Sdf.ValueTypeNames.Float).Set(desc.joint_damping * _DEG)  # [N m s / deg]


def build_stage(desc: RobotDescription = H1, *, standing: bool = True) -> Usd.Stage:
    """The physics USD stage of ``desc`` (in memory). See the module docstring for its layout.

    Args:
        desc: The robot table.
        standing: Root at the standing height (as the MJCF), else at the table's root position.

    Raises:
        ValueError: A body, joint, geom or site name is not a valid USD prim name or clashes with a
            sibling prim; ``1 / timestep`` is not a whole number (``newton:timeStepsPerSecond``).
    """
    pxr = _pxr()
    Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade = pxr
    _check_names(Sdf, desc)
    steps = round(1.0 / desc.timestep)
    if not math.isclose(steps * desc.timestep, 1.0, rel_tol=1e-9):
        raise ValueError(f"timestep {desc.timestep} s: 1 / timestep must be a whole number of steps per second")
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(0.0)

    root_path = f"/{desc.name}"
    robot = UsdGeom.Xform.Define(stage, root_path).GetPrim()
    stage.SetDefaultPrim(robot)
    UsdPhysics.ArticulationRootAPI.Apply(robot)

    UsdGeom.Scope.Define(stage, f"{root_path}/materials")
    material = UsdShade.Material.Define(stage, f"{root_path}/materials/contact")
    mat_api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    mat_api.CreateStaticFrictionAttr(desc.friction[0])
    mat_api.CreateDynamicFrictionAttr(desc.friction[0])
    mat_api.CreateRestitutionAttr(0.0)
    material.GetPrim().ApplyAPI("NewtonMaterialAPI")
    material.GetPrim().CreateAttribute("newton:torsionalFriction", Sdf.ValueTypeNames.Float).Set(desc.friction[1])
    material.GetPrim().CreateAttribute("newton:rollingFriction", Sdf.ValueTypeNames.Float).Set(desc.friction[2])

    poses = body_world_poses(desc, standing=standing)
    for body in desc.bodies:
        path = f"{root_path}/{body.name}"
        prim = UsdGeom.Xform.Define(stage, path).GetPrim()
        _set_xform(UsdGeom, Gf, prim, *poses[body.name])
        UsdPhysics.RigidBodyAPI.Apply(prim)
        mass = UsdPhysics.MassAPI.Apply(prim)
        inert = body.inertial
        mass.CreateMassAttr(inert.mass)
        mass.CreateCenterOfMassAttr(Gf.Vec3f(*inert.pos))
        mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*inert.diaginertia))
        mass.CreatePrincipalAxesAttr(_quatf(Gf, inert.quat))
        for k, g in enumerate(body.geoms):
            _add_geom(pxr, stage, path, body.name, k, g, body.rgba, material)
        for s in body.sites:
            site = UsdGeom.Sphere.Define(stage, f"{path}/{s.name}")
            site.CreateRadiusAttr(SITE_RADIUS)
            site.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(site, Usd.TimeCode.Default()))
            site.CreatePurposeAttr(UsdGeom.Tokens.guide)
            _set_xform(UsdGeom, Gf, site.GetPrim(), s.pos, (1.0, 0.0, 0.0, 0.0))
            site.GetPrim().ApplyAPI("NewtonSiteAPI")

    for a, b in desc.contact_excludes:
        pairs = UsdPhysics.FilteredPairsAPI.Apply(stage.GetPrimAtPath(f"{root_path}/{a}"))
        pairs.CreateFilteredPairsRel().AddTarget(Sdf.Path(f"{root_path}/{b}"))

    joints_path = f"{root_path}/joints"
    UsdGeom.Scope.Define(stage, joints_path)
    for body in desc.bodies:
        if body.joint is not None:
            _add_joint(pxr, stage, desc, body, joints_path, root_path)

    scene = UsdPhysics.Scene.Define(stage, SCENE_PATH)
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(GRAVITY)
    scene.GetPrim().ApplyAPI("NewtonSceneAPI")
    scene.GetPrim().CreateAttribute("newton:timeStepsPerSecond", Sdf.ValueTypeNames.Int).Set(steps)
    return stage


def usd_text(desc: RobotDescription = H1, *, standing: bool = True) -> str:
    """The ``.usda`` text of :func:`build_stage` (deterministic)."""
    stage = build_stage(desc, standing=standing)  # keep the stage alive while its layer is read
    return stage.GetRootLayer().ExportToString()


def write_usd(path: str | os.PathLike, desc: RobotDescription = H1, *, standing: bool = True) -> Path:
    """Write :func:`usd_text` to ``path`` atomically; returns the path."""
    path = Path(path)
    write_text_atomic(path, usd_text(desc, standing=standing))
    return path

"""A rollout file as an animated USD stage (usd-core), for usdview, Omniverse, Blender.

Stage layout (``E`` recorded envs side by side along +y, ``spacing`` apart)::

    /World                                 default prim (Xform)
      ground                               Mesh: a square at z = 0 under every env's path
      env_<id>                             Xform translated to (0, k * spacing, 0)
        h1                                 reference to assets/h1_usd/h1.usda (its prim names kept)
          pelvis, left_hip_yaw_link, ...   time-sampled xformOp:translate / xformOp:orient: the
                                           world pose of the body (rollout ``body_pos``/``body_quat``,
                                           i.e. MuJoCo FK of the recorded qpos) relative to env_<id>
        goals
          left_hand_target, right_hand_target   Spheres at the commanded hand positions (world)
          velocity_command                 Xform arrow (shaft + head along its x) on the ground under
                                           the pelvis, turned to the commanded planar velocity, x
                                           scaled by its speed [m per m/s], hidden when it is ~0;
                                           ``warploco:yawRateCommand`` [rad/s] time-sampled on it

Stage metadata: up axis Z, metres, ``timeCodesPerSecond`` = ``framesPerSecond`` = the rollout's fps
(50), time codes 0 .. T - 1 (one sample per frame). The body prims of the asset are siblings placed
at world poses, so animating their own transform ops animates the robot exactly; they are marked
``physics:kinematicEnabled`` (their motion is prescribed, not simulated).

The text is a pure function of the rollout and the options (no time stamps, no absolute paths unless
the asset lies on another branch of the file system), so writing twice gives byte-identical files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warploco.atomic import atomic_path
from warploco.export.rollout import Rollout, RolloutError, load_rollout
from warploco.imitation.motion_lib import heading

ROOT_PATH = "/World"
"""Default prim of the stage."""
ROBOT_PRIM = "h1"
"""Name of each env's reference to the robot asset."""
HAND_TARGET_PRIMS = ("left_hand_target", "right_hand_target")
VELOCITY_PRIM = "velocity_command"


@dataclass(kw_only=True)
class UsdExportCfg:
    """How a rollout becomes a stage."""

    spacing: float = 2.0
    """Distance between neighbouring envs along +y [m]."""
    target_radius: float = 0.04
    """Radius of the hand-target spheres [m]."""
    arrow_height: float = 0.03
    """Height of the velocity arrow above the ground [m]."""
    min_speed: float = 0.01
    """The velocity arrow is hidden while the commanded planar speed is below this [m/s]."""
    ground_margin: float = 1.5
    """The ground square extends this far beyond every body's path [m]."""
    flatten: bool = False
    """Write one self-contained layer (the robot asset copied in) instead of referencing the asset
    file by a relative path."""


def asset_path() -> Path:
    """The committed robot asset, ``assets/h1_usd/h1.usda``."""
    from warploco.assets import ASSET_DIR, USD_FILE

    return ASSET_DIR / USD_FILE


def asset_bodies(asset: str | os.PathLike) -> tuple[str, ...]:
    """Names of the rigid-body prims (``PhysicsRigidBodyAPI``) directly under the asset's default prim."""
    from pxr import Usd, UsdPhysics

    stage = Usd.Stage.Open(str(asset))
    if stage is None or not stage.GetDefaultPrim():
        raise ValueError(f"{asset}: not a USD file with a default prim")
    return tuple(p.GetName() for p in stage.GetDefaultPrim().GetChildren() if p.HasAPI(UsdPhysics.RigidBodyAPI))


def export_usd(
    rollout: Rollout | str | os.PathLike,
    out: str | os.PathLike,
    *,
    envs: Sequence[int] | None = None,
    cfg: UsdExportCfg | None = None,
    asset: str | os.PathLike | None = None,
) -> Path:
    """Write the animated stage of ``rollout`` (module docstring) to ``out``, atomically.

    Args:
        rollout: A :class:`Rollout` or the path of a rollout file.
        out: ``.usda`` (text), ``.usdc`` (binary) or ``.usd`` (binary) file.
        envs: Positions along the rollout's env axis to show (default: all).
        cfg: Export options (default :class:`UsdExportCfg`).
        asset: The robot's USD (default :func:`asset_path`).

    Returns: ``out``. Raises ``ValueError`` (``RolloutError`` for the rollout) naming the file and
    what was expected; no output file is left then.
    """
    from pxr import Sdf, Usd

    cfg = cfg or UsdExportCfg()
    out = Path(out)
    asset = Path(asset) if asset is not None else asset_path()
    if out.suffix not in (".usd", ".usda", ".usdc"):
        raise ValueError(f"--out {out}: expected a .usd, .usda or .usdc file")
    if not asset.is_file():
        raise FileNotFoundError(f"robot asset {asset} does not exist (run `warploco assets`)")
    if not cfg.spacing >= 0 or not cfg.target_radius > 0 or not cfg.min_speed >= 0:
        raise ValueError(f"USD export options: need spacing >= 0, target_radius > 0, min_speed >= 0, got {cfg}")
    bodies = asset_bodies(asset)
    if isinstance(rollout, Rollout):
        missing = [b for b in bodies if b not in rollout.body_names]
        if missing:
            where = rollout.path or "rollout"
            raise RolloutError(f"{where}: field 'body_names': missing bodies {', '.join(missing)} of {asset}")
    else:
        rollout = load_rollout(rollout, required_bodies=bodies)
    cols = _env_columns(rollout, envs)

    with atomic_path(out) as path:
        tmp = str(path)
        layer = Sdf.Layer.CreateNew(tmp)
        if layer is None:
            raise OSError(f"could not create {tmp}")
        stage = Usd.Stage.Open(layer)
        ref = os.path.relpath(asset.resolve(), out.parent.resolve())
        _author(stage, rollout, cols, bodies, cfg, asset_ref=ref)
        if cfg.flatten:
            flat = stage.Flatten(addSourceFileComment=False)
            if not flat.Export(tmp):
                raise OSError(f"could not write {tmp}")
        else:
            stage.GetRootLayer().Save()
    return out


def _env_columns(rollout: Rollout, envs: Sequence[int] | None) -> list[int]:
    if envs is None:
        return list(range(rollout.num_envs))
    cols = [int(e) for e in envs]
    bad = [e for e in cols if not 0 <= e < rollout.num_envs]
    if bad or not cols or len(set(cols)) != len(cols):
        raise ValueError(
            f"{rollout.path or 'rollout'}: envs {cols}: expected distinct positions in [0, {rollout.num_envs})"
        )
    return cols


def _author(stage, r: Rollout, cols: list[int], bodies: tuple[str, ...], cfg: UsdExportCfg, *, asset_ref: str) -> None:
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt

    T = r.num_frames
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(T - 1)
    stage.SetTimeCodesPerSecond(r.fps)
    stage.SetFramesPerSecond(r.fps)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    layer = stage.GetRootLayer()
    layer.customLayerData = {
        "warploco": {
            "format": "warploco-rollout-usd",
            "fps": float(r.fps),
            "frames": int(T),
            "env_ids": Vt.IntArray([int(r.env_ids[c]) for c in cols]),
            "source": r.path.name if r.path is not None else "",
        }
    }
    world = UsdGeom.Xform.Define(stage, ROOT_PATH)
    stage.SetDefaultPrim(world.GetPrim())
    times = [Usd.TimeCode(float(t)) for t in range(T)]
    body_cols = [r.body_index(b) for b in bodies]
    offsets = [np.array([0.0, k * cfg.spacing, 0.0]) for k in range(len(cols))]
    _ground(stage, r, cols, offsets, cfg)

    samples: list[tuple[Sdf.Path, list]] = []  # attribute path, per-frame values (set in one change block)
    for k, c in enumerate(cols):
        env_path = f"{ROOT_PATH}/env_{int(r.env_ids[c])}"
        env = UsdGeom.Xform.Define(stage, env_path)
        env.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*offsets[k]))
        robot = stage.DefinePrim(f"{env_path}/{ROBOT_PRIM}")
        robot.GetReferences().AddReference(asset_ref)
        for name, b in zip(bodies, body_cols, strict=True):
            prim = stage.GetPrimAtPath(f"{env_path}/{ROBOT_PRIM}/{name}")
            if not prim:
                raise ValueError(f"robot asset: no body prim {name!r} under the referenced default prim")
            prim.CreateAttribute(UsdPhysics.Tokens.physicsKinematicEnabled, Sdf.ValueTypeNames.Bool).Set(True)
            tr = prim.GetAttribute("xformOp:translate")
            ori = prim.GetAttribute("xformOp:orient")
            if tr.GetTypeName() != Sdf.ValueTypeNames.Double3 or ori.GetTypeName() != Sdf.ValueTypeNames.Quatd:
                raise ValueError(f"robot asset: body {name!r} needs double3 xformOp:translate and quatd xformOp:orient")
            p, q = r.body_pos[:, c, b], r.body_quat[:, c, b]
            samples.append((tr.GetPath(), [Gf.Vec3d(*v) for v in p.tolist()]))
            samples.append((ori.GetPath(), [Gf.Quatd(v[0], v[1], v[2], v[3]) for v in q.tolist()]))
        samples += _goals(stage, r, c, f"{env_path}/goals", cfg)

    # Opinions exist now (authored above at the default time); fill the time samples through Sdf.
    for path, _ in samples:
        attr = stage.GetAttributeAtPath(path)
        if not layer.GetAttributeAtPath(path):
            attr.Set(attr.Get())  # create the spec in the root layer
    with Sdf.ChangeBlock():
        for path, values in samples:
            for t, v in zip(times, values, strict=True):
                layer.SetTimeSample(path, t.GetValue(), v)


def _goals(stage, r: Rollout, c: int, path: str, cfg: UsdExportCfg) -> list:
    """Goal prims of one env; returns their (attribute path, per-frame values) samples."""
    from pxr import Gf, Sdf, UsdGeom

    UsdGeom.Scope.Define(stage, path)
    out = []
    colours = ((0.1, 0.8, 0.2), (0.9, 0.3, 0.1))
    for h, (name, rgb) in enumerate(zip(HAND_TARGET_PRIMS, colours, strict=True)):
        s = UsdGeom.Sphere.Define(stage, f"{path}/{name}")
        s.CreateRadiusAttr(cfg.target_radius)
        s.CreateExtentAttr([(-cfg.target_radius,) * 3, (cfg.target_radius,) * 3])
        s.CreateDisplayColorAttr([rgb])
        op = s.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        op.Set(Gf.Vec3d(*r.hand_target_w[0, c, h]))
        out.append((op.GetAttr().GetPath(), [Gf.Vec3d(*v) for v in r.hand_target_w[:, c, h].tolist()]))

    # Velocity arrow: unit length along +x before scaling.
    arrow = UsdGeom.Xform.Define(stage, f"{path}/{VELOCITY_PRIM}")
    shaft = UsdGeom.Cylinder.Define(stage, f"{path}/{VELOCITY_PRIM}/shaft")
    shaft.CreateAxisAttr(UsdGeom.Tokens.x)
    shaft.CreateRadiusAttr(0.015)
    shaft.CreateHeightAttr(0.8)
    shaft.CreateExtentAttr([(-0.4, -0.015, -0.015), (0.4, 0.015, 0.015)])
    shaft.AddTranslateOp().Set(Gf.Vec3d(0.4, 0.0, 0.0))
    head = UsdGeom.Cone.Define(stage, f"{path}/{VELOCITY_PRIM}/head")
    head.CreateAxisAttr(UsdGeom.Tokens.x)
    head.CreateRadiusAttr(0.04)
    head.CreateHeightAttr(0.2)
    head.CreateExtentAttr([(-0.1, -0.04, -0.04), (0.1, 0.04, 0.04)])
    head.AddTranslateOp().Set(Gf.Vec3d(0.9, 0.0, 0.0))
    for g in (shaft, head):
        g.CreateDisplayColorAttr([(0.95, 0.8, 0.1)])

    root = r.qpos[:, c, 0:3]
    q = r.qpos[:, c, 3:7] / np.linalg.norm(r.qpos[:, c, 3:7], axis=-1, keepdims=True)
    yaw = heading(q)
    vx, vy = r.command[:, c, 0], r.command[:, c, 1]
    wx = np.cos(yaw) * vx - np.sin(yaw) * vy
    wy = np.sin(yaw) * vx + np.cos(yaw) * vy
    speed = np.hypot(wx, wy)
    direction = np.arctan2(wy, wx)
    pos = np.stack([root[:, 0], root[:, 1], np.full_like(speed, cfg.arrow_height)], axis=-1)
    t_op = arrow.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    r_op = arrow.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    s_op = arrow.AddScaleOp(UsdGeom.XformOp.PrecisionDouble)
    vis = arrow.CreateVisibilityAttr(UsdGeom.Tokens.inherited)
    yaw_rate = arrow.GetPrim().CreateAttribute("warploco:yawRateCommand", Sdf.ValueTypeNames.Double)
    t_op.Set(Gf.Vec3d(*pos[0]))
    r_op.Set(Gf.Quatd(1.0, 0.0, 0.0, 0.0))
    s_op.Set(Gf.Vec3d(1.0, 1.0, 1.0))
    yaw_rate.Set(float(r.command[0, c, 2]))
    half = 0.5 * direction
    out += [
        (t_op.GetAttr().GetPath(), [Gf.Vec3d(*v) for v in pos.tolist()]),
        (r_op.GetAttr().GetPath(), [Gf.Quatd(math.cos(h), 0.0, 0.0, math.sin(h)) for h in half.tolist()]),
        (s_op.GetAttr().GetPath(), [Gf.Vec3d(max(s, cfg.min_speed), 1.0, 1.0) for s in speed.tolist()]),
        (vis.GetPath(), [UsdGeom.Tokens.inherited if s >= cfg.min_speed else UsdGeom.Tokens.invisible for s in speed]),
        (yaw_rate.GetPath(), [float(v) for v in r.command[:, c, 2]]),
    ]
    return out


def _ground(stage, r: Rollout, cols: list[int], offsets: list[np.ndarray], cfg: UsdExportCfg) -> None:
    """A square Mesh at z = 0 covering every shown body's path plus a margin."""
    from pxr import Gf, UsdGeom

    pts = np.concatenate([r.body_pos[:, c, :, :2].reshape(-1, 2) + o[:2] for c, o in zip(cols, offsets, strict=True)])
    lo, hi = pts.min(0) - cfg.ground_margin, pts.max(0) + cfg.ground_margin
    ground = UsdGeom.Mesh.Define(stage, f"{ROOT_PATH}/ground")
    corners = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    ground.CreatePointsAttr([Gf.Vec3f(float(x), float(y), 0.0) for x, y in corners])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    ground.CreateNormalsAttr([Gf.Vec3f(0.0, 0.0, 1.0)] * 4)
    ground.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    ground.CreateExtentAttr([Gf.Vec3f(float(lo[0]), float(lo[1]), 0.0), Gf.Vec3f(float(hi[0]), float(hi[1]), 0.0)])
    ground.CreateDisplayColorAttr([(0.45, 0.47, 0.5)])
    ground.CreateDoubleSidedAttr(True)

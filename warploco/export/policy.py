"""A trained policy for deployment: ONNX and TorchScript models plus a JSON sidecar.

Both models map the **raw** policy observation (the env's 72 entries, already scaled and clipped
as :mod:`warploco.kernels.observations` builds them) to the action (19): the empirical observation
normalisation of the checkpoint's actor (``(x - mean) / (std + eps)``) is inside the model, and the
output is the Gaussian policy's mean (rsl-rl ``MLPModel.as_onnx`` / ``as_jit``). Input ``obs``
(batch, 72) float32, output ``actions`` (batch, 19) float32; the batch size is free.

The sidecar (:class:`PolicySpec`, ``policy.json``) holds what a controller needs around the model:
the observation layout with per-entry scale and offset (``obs = clip((quantity - offset) * scale)``),
the command layout, joint order, default pose, PD gains and torque limits, the action scale and clip
(``q* = q_default + action_scale * clip(a, -action_clip, action_clip)``, ``tau = kp (q* - q) - kd qd``),
and the control rate.

Version 2 (:data:`FORMAT_VERSION`) also states, so that a deployer cannot misread it: the observation
and control formulas as strings (``obs_formula``, ``control``), term descriptions that never ask to
subtract what the offset already subtracts, the training distribution (``training``: command ranges,
hand-goal distribution, seed, fall and reset settings), the simulator settings read from the MjModel the
env builds (``sim``), the frames of every quantity (``frames``) and the PPO update count as the
iteration. The JSON is strict (no NaN/Infinity tokens). A version-1 sidecar still loads (its v2 fields
are ``None``, a warning names the upgrade); :func:`upgrade_sidecar` turns it into version 2 from the
run folder's ``config.json``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from warploco.atomic import atomic_path

log = logging.getLogger(__name__)

FORMAT = "warploco-policy"
"""Value of the sidecar's ``format`` field."""
FORMAT_VERSION = 2
"""Version of the sidecar layout (1: no formulas, training distribution, sim settings or frames)."""
READABLE_VERSIONS = (1, 2)
"""Versions :func:`load_policy_spec` reads (1 with a warning: upgrade it with :func:`upgrade_sidecar`)."""

OBS_FORMULA = "obs[i] = clip((x[i] - obs_offset[i]) * obs_scale[i], -obs_clip, obs_clip)"
"""How the observation entry ``i`` is made from the raw quantity ``x[i]`` (``obs_layout`` order)."""

_OBS_DOC = {
    "base_ang_vel": ("rad/s", "pelvis angular velocity in the pelvis body frame (MuJoCo free-joint qvel[3:6])"),
    "projected_gravity": ("-", "unit vector: world (0, 0, -1) expressed in the pelvis body frame"),
    "joint_pos": (
        "rad",
        "joint angles q, joint_names order; obs_offset holds the default pose, so x is the raw angle "
        "(do not subtract the default pose yourself)",
    ),
    "joint_vel": ("rad/s", "joint velocities, joint_names order (raw, offset 0)"),
    "last_action": ("-", "the previous step's action after clipping (non-finite entries zeroed); 0 at the first step"),
    "command": (
        "m/s, rad/s, m",
        "goal: vx*, vy* (heading frame), yaw rate* (world z), left hand xyz, right hand xyz "
        "(relative to the pelvis origin, heading frame)",
    ),
}


@dataclass(kw_only=True)
class PolicySpec:
    """The sidecar: everything around the model a deployment needs (SI units, radians)."""

    format: str = FORMAT
    format_version: int = FORMAT_VERSION
    robot: str
    """Robot name (``h1``)."""
    checkpoint: str
    """File name of the checkpoint the models came from."""
    iteration: int
    """Training iteration of that checkpoint."""
    model_input: str
    """Name of the models' input (``obs``), shape (batch, obs_dim) float32, raw observation."""
    model_output: str
    """Name of the models' output (``actions``), shape (batch, action_dim) float32."""
    obs_normalization_in_model: bool
    """The model normalises its input itself (feed it the raw observation)."""
    obs_dim: int
    obs_layout: list[dict[str, Any]]
    """Blocks of the observation: ``name``, ``start``, ``stop``, ``unit``, ``description``."""
    obs_scale: list[float]
    """Per entry: obs = clip((quantity - obs_offset) * obs_scale, -obs_clip, obs_clip)."""
    obs_offset: list[float]
    obs_clip: float
    command_layout: dict[str, list[int]]
    """Blocks of the 9-entry goal (``[start, stop]``)."""
    action_dim: int
    joint_names: list[str]
    """Action / joint order."""
    default_joint_pos: list[float]
    """q_default [rad]."""
    action_scale: float
    """q* = q_default + action_scale * clip(a) [rad per unit action]."""
    action_clip: float
    """Actions are clipped to [-action_clip, action_clip] first."""
    kp: list[float]
    """PD stiffness per joint [N m / rad]."""
    kd: list[float]
    """PD damping per joint [N m s / rad]."""
    torque_limit: list[float]
    """Symmetric motor torque limits [N m]: tau = clip(kp (q* - q) - kd qd, -limit, limit)."""
    joint_range: list[list[float]]
    """Joint position limits (lower, upper) [rad]."""
    control_rate_hz: float
    """Policy rate [Hz]."""
    policy_dt: float
    """Seconds per policy step."""
    physics_dt: float
    """Simulation step the policy was trained with [s] (PD torques recomputed every step)."""
    decimation: int
    """Physics steps per policy step."""
    # ---- version 2 (None in a version-1 sidecar) ----
    obs_formula: str | None = None
    """:data:`OBS_FORMULA`."""
    control: dict[str, Any] | None = None
    """The action -> PD target -> torque formulas, their update rate and the first step's last_action."""
    training: dict[str, Any] | None = None
    """Training distribution: seed, command ranges, hand-goal distribution, falls, resets."""
    sim: dict[str, Any] | None = None
    """Simulator settings of the env's MjModel: timestep, solver, iterations, damping, armature,
    friction, collisions."""
    frames: dict[str, str] | None = None
    """Frame and origin of every quantity (heading frame, yaw-rate axis, pelvis origin, the imu site)."""
    env_cfg: dict[str, Any] | None = None
    """The training env's whole configuration (``warploco.config.EnvCfg`` as a dict): what
    ``warploco eval --policy`` rebuilds the MuJoCo Warp env from."""
    upgraded_from: dict[str, Any] | None = None
    """Set by :func:`upgrade_sidecar`: the version-1 sidecar's iteration and the config it used."""

    def to_json(self) -> str:
        return strict_json(dataclasses.asdict(self))


def strict_json(obj: Any) -> str:
    """``obj`` as indented, key-sorted strict JSON: NaN/Inf floats become ``null`` (never a bare token)."""

    def clean(v):
        if isinstance(v, float) and not np.isfinite(v):
            return None
        if isinstance(v, (np.floating, np.integer)):
            return clean(v.item())
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"


@dataclass(frozen=True)
class PolicyExport:
    """Paths written by :func:`export_policy`."""

    onnx: Path
    torchscript: Path
    sidecar: Path

    def paths(self) -> list[Path]:
        return [self.onnx, self.torchscript, self.sidecar]


def load_policy_spec(path: str | os.PathLike) -> PolicySpec:
    """Read a sidecar; ``ValueError`` naming the file and field when it is not one of this format.

    Version 1 still loads (fields of version 2 ``None``) with a warning naming the upgrade
    (:func:`upgrade_sidecar` with the run's ``config.json``, or ``warploco export-policy`` again).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy sidecar {path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: not a strict-JSON policy sidecar ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: field 'format': expected {FORMAT!r}")
    version = data.get("format_version")
    if version not in READABLE_VERSIONS:
        raise ValueError(f"{path}: field 'format_version': expected {FORMAT_VERSION}, got {version!r}")
    names = {f.name for f in dataclasses.fields(PolicySpec)}
    required = names - {"upgraded_from"} - (set(_V2_FIELDS) if version == 1 else set())
    missing, unknown = sorted(required - set(data)), sorted(set(data) - names)
    if version == 1:
        unknown = sorted(set(unknown) | (set(data) & {*_V2_FIELDS, "upgraded_from"}))
    if missing or unknown:
        raise ValueError(f"{path}: missing fields {missing}, unknown fields {unknown}")
    if version == 1:
        log.warning(
            "%s: sidecar format_version 1 (no formulas, training distribution, sim settings or frames; "
            "its iteration may be rsl-rl's lagging counter): upgrade it with "
            "warploco.export.policy.upgrade_sidecar(%s, RUN/config.json) or export the checkpoint again",
            path,
            path.name,
        )
    return PolicySpec(**data)


def _refuse_constant(name: str):
    raise ValueError(f"non-standard JSON token {name}")


_V2_FIELDS = ("obs_formula", "control", "training", "sim", "frames", "env_cfg")
"""Fields that version 1 lacks."""

HAND_AXES = ("left_x", "left_y", "left_z", "right_x", "right_y", "right_z")
"""Axes of the hand-goal statistics (pelvis-relative, heading frame)."""


def obs_scale_offset(obs_cfg) -> tuple[np.ndarray, np.ndarray]:
    """Per-entry ``(obs_scale, obs_offset)`` of the policy observation this code builds from an
    ``ObservationCfg`` (:mod:`warploco.kernels.observations`: joint angles offset by the default pose)."""
    from warploco import robot
    from warploco.kernels import observations

    o = obs_cfg
    dim = observations.POLICY_OBS_DIM
    scale, offset = np.ones(dim), np.zeros(dim)
    sl = observations.POLICY_SLICES
    scale[sl["base_ang_vel"]] = o.ang_vel_scale
    scale[sl["joint_pos"]] = o.joint_pos_scale
    offset[sl["joint_pos"]] = robot.H1.default_joint_pos
    scale[sl["joint_vel"]] = o.joint_vel_scale
    cmd = sl["command"].start
    cs = o.command_scale
    scale[cmd : cmd + 9] = [cs[0], cs[1], cs[2], *([cs[3]] * 6)]
    return scale, offset


def hand_goal_stats(hand: np.ndarray | None, source: str) -> dict[str, Any]:
    """The hand-goal distribution entry of ``training``: source, count, per-axis min / max / mean
    (:data:`HAND_AXES`; ``None`` when the set is not available)."""
    if hand is None:
        return {"source": source, "axes": list(HAND_AXES), "count": None, "min": None, "max": None, "mean": None}
    h = np.asarray(hand, np.float64).reshape(-1, 6)
    return {
        "source": source,
        "axes": list(HAND_AXES),
        "count": int(h.shape[0]),
        "min": h.min(axis=0).round(6).tolist(),
        "max": h.max(axis=0).round(6).tolist(),
        "mean": h.mean(axis=0).round(6).tolist(),
    }


def training_hand_goals(env_cfg, motions: str | os.PathLike | None) -> dict[str, Any]:
    """Hand-goal distribution of a training run: the motion library's hand targets when the run had
    one (``motions``; ``count`` etc. ``None`` if that file is not here), else the default reachable set
    (:func:`warploco.kernels.commands.default_hand_targets` of ``env_cfg.commands``)."""
    c = env_cfg.commands
    ws = int(getattr(c, "workspace_hand_targets", 0))
    if motions is not None:
        src = f"motion library {motions} (every frame's hand positions)"
        if not Path(motions).is_file():
            return hand_goal_stats(None, src + "; file not available at export")
        from warploco.imitation.motion_lib import MotionLibrary

        hand = MotionLibrary.load(Path(motions)).hand_targets()
        if ws <= 0:
            return hand_goal_stats(hand, src)
    elif ws <= 0:
        return dict(_default_set_stats(int(c.num_hand_targets), int(c.hand_target_seed), float(c.hand_joint_radius)))
    else:
        hand, src = None, ""
    # the env's set with the workspace on (H1GoalEnv._build_buffers): default-pose pair + workspace (+ library)
    from warploco.kernels import commands

    rows = [commands.default_hand_positions()[None]]
    rows.append(commands.default_hand_targets(ws, int(c.hand_target_seed), joint_radius=float(c.hand_joint_radius)))
    if hand is not None:
        rows.append(hand)
    src = (
        f"default-pose hands + {ws} workspace targets (kernels.commands.default_hand_targets: seed="
        f"{c.hand_target_seed}, joint_radius={c.hand_joint_radius} rad)" + (f" + {src}" if src else "")
    )
    return hand_goal_stats(np.concatenate([np.asarray(r, np.float64).reshape(-1, 2, 3) for r in rows]), src)


@functools.lru_cache(maxsize=8)
def _default_set_stats(num: int, seed: int, radius: float) -> dict[str, Any]:
    from warploco.kernels import commands

    hand = commands.default_hand_targets(num, seed, joint_radius=radius)
    src = (
        f"default reachable set (kernels.commands.default_hand_targets: num={num}, seed={seed}, "
        f"joint_radius={radius} rad)"
    )
    return hand_goal_stats(hand, src)


def training_info(env_cfg, hand_goals: dict[str, Any]) -> dict[str, Any]:
    """The ``training`` entry of a version-2 sidecar from the run's ``EnvCfg``."""
    c, t, r = env_cfg.commands, env_cfg.terminations, env_cfg.resets
    return {
        "seed": int(env_cfg.seed),
        "command_ranges": {
            "lin_vel_x": list(c.lin_vel_x),
            "lin_vel_y": list(c.lin_vel_y),
            "yaw_rate": list(c.yaw_rate),
            "units": "m/s (heading frame), m/s (heading frame), rad/s (world z)",
            "standing_prob": float(c.standing_prob),
            "resample_interval_s": list(c.resample_interval),
        },
        "hand_goals": hand_goals,
        "hand_curriculum": {
            "start_fraction": float(c.hand_curriculum_start),
            "steps": int(c.hand_curriculum_steps),
            "order": "nearest to the library's median hand pair (default set: the default pose's hands) first",
        },
        "falls": {
            "min_base_height_m": float(t.min_base_height),
            "max_tilt_rad": float(t.max_tilt),
            "rule": "fall when pelvis origin height < min_base_height or the pelvis z axis tilts more than max_tilt",
        },
        "episode_length_s": float(t.episode_length_s),
        "resets": {
            "joint_pos_noise_rad": float(r.joint_pos_noise),
            "joint_vel_noise_rad_s": float(r.joint_vel_noise),
            "root_vel_noise": float(r.root_vel_noise),
            "random_yaw": bool(r.random_yaw),
            "reference_prob": float(r.reference_prob),
            "ground_clearance_m": float(r.ground_clearance),
            "distribution": "uniform per component around the default standing pose, then lowered/raised "
            "so the lowest geom point is ground_clearance above the floor",
        },
        "foot_contact_max_dist_m": float(env_cfg.rewards.contact_max_dist),
    }


def control_info(env_cfg) -> dict[str, Any]:
    """The ``control`` entry of a version-2 sidecar."""
    s = env_cfg.sim
    return {
        "action": "a = the model's output: the Gaussian policy's deterministic mean (no sampling)",
        "action_processing": "a <- clip(a, -action_clip, action_clip); NaN/Inf entries -> 0 first",
        "pd_target": "q* = default_joint_pos + action_scale * a   [rad], held for the whole policy step",
        "torque": "tau = clip(kp * (q* - q) - kd * qd, -torque_limit, torque_limit)   [N m], motor j drives joint j",
        "torque_update": f"torques recomputed every physics step (decimation {s.decimation} at dt {s.dt} s) "
        "from that step's q, qd",
        "last_action_at_start": "0 (every entry) at the first step of an episode",
        "last_action": "the previous policy step's processed action a (after clipping)",
        "step_order": "build obs from the current state and this step's goal -> act -> decimation x "
        "(PD torque, physics step)",
    }


def frames_info() -> dict[str, str]:
    """The ``frames`` entry of a version-2 sidecar."""
    from warploco import robot

    return {
        "pelvis_origin": f"origin of the root body {robot.ROOT_BODY!r} (free-joint qpos[0:3]), not its centre of mass",
        "heading_frame": "yaw-only frame of the pelvis: rotation about world z by the yaw of the pelvis x axis "
        "projected on the ground plane",
        "base_lin_vel": "velocity of the pelvis origin (free-joint qvel[0:3], world) rotated into the heading frame",
        "base_ang_vel": "pelvis angular velocity in the pelvis body frame (free-joint qvel[3:6])",
        "yaw_rate": "world z component of the pelvis angular velocity (the yaw-rate axis)",
        "hand_positions": f"sites {robot.HAND_SITES} minus the pelvis origin, in the heading frame",
        "imu_site": f"the model's {robot.IMU_SITE!r} site is on {robot.TORSO_BODY!r}, not the pelvis: the "
        "observation's angular velocity and gravity are the pelvis's (rotate an imu reading by the torso joint)",
        "world": "z up, gravity (0, 0, -9.81) m/s^2, floor at z = 0",
    }


def sim_info(env_cfg) -> dict[str, Any]:
    """The ``sim`` entry of a version-2 sidecar, read from the MjModel the env builds."""
    import mujoco

    from warploco import robot
    from warploco.rl.engine_mujoco import build_model

    m = build_model(env_cfg.sim)
    s = env_cfg.sim
    jids = [m.joint(n).id for n in robot.JOINT_NAMES]
    dofs = m.jnt_dofadr[jids]
    floor = m.geom(robot.FLOOR_GEOM).id
    robot_geoms = [g for g in range(m.ngeom) if g != floor]
    fr = np.unique(m.geom_friction[robot_geoms], axis=0)
    return {
        "engine": f"MuJoCo Warp (trained); MjModel of mujoco {mujoco.__version__}",
        "timestep_s": float(m.opt.timestep),
        "decimation": int(s.decimation),
        "integrator": mujoco.mjtIntegrator(m.opt.integrator).name,
        "solver": mujoco.mjtSolver(m.opt.solver).name,
        "iterations": int(m.opt.iterations),
        "ls_iterations": int(m.opt.ls_iterations),
        "tolerance": float(m.opt.tolerance),
        "cone": mujoco.mjtCone(m.opt.cone).name,
        "gravity": m.opt.gravity.tolist(),
        "joint_damping": m.dof_damping[dofs].tolist(),
        "joint_armature": m.dof_armature[dofs].tolist(),
        "friction_robot_geoms": fr.tolist(),
        "friction_floor": m.geom_friction[floor].tolist(),
        "friction_combination": "MuJoCo default: the larger of the two geoms' coefficients (no priorities set)",
        "collisions": {
            "robot_floor": True,
            "self_collisions": bool(s.self_collisions),
            "leg_collisions": bool(s.leg_collisions and not s.self_collisions),
            "leg_collision_links": [f"{side}_{k}" for side in ("left", "right") for k in robot.LEG_COLLISION_LINKS],
            "rule": "robot-floor always; with self_collisions off, only the other leg's knee/ankle links "
            "collide when leg_collisions is on; excluded pairs: "
            + ", ".join(f"{a}-{b}" for a, b in robot.H1.contact_excludes),
        },
        "nconmax": int(s.nconmax),
        "njmax": int(s.njmax),
        "total_mass_kg": float(m.body_mass.sum()),
    }


def _spec(
    env_cfg,
    *,
    checkpoint: str,
    iteration: int,
    obs_normalization_in_model: bool,
    hand_goals: dict[str, Any],
) -> PolicySpec:
    from warploco import robot
    from warploco.config import to_dict
    from warploco.kernels import commands, observations

    o = env_cfg.observations
    scale, offset = obs_scale_offset(o)
    layout = [
        {"name": k, "start": v.start, "stop": v.stop, "unit": _OBS_DOC[k][0], "description": _OBS_DOC[k][1]}
        for k, v in observations.POLICY_SLICES.items()
    ]
    return PolicySpec(
        robot=robot.H1.name,
        checkpoint=checkpoint,
        iteration=int(iteration),
        model_input="obs",
        model_output="actions",
        obs_normalization_in_model=bool(obs_normalization_in_model),
        obs_dim=observations.POLICY_OBS_DIM,
        obs_layout=layout,
        obs_scale=scale.tolist(),
        obs_offset=offset.tolist(),
        obs_clip=float(o.clip),
        command_layout={k: [v.start, v.stop] for k, v in commands.COMMAND_SLICES.items()},
        action_dim=robot.NUM_JOINTS,
        joint_names=list(robot.JOINT_NAMES),
        default_joint_pos=robot.H1.default_joint_pos.tolist(),
        action_scale=float(env_cfg.control.action_scale),
        action_clip=float(env_cfg.control.action_clip),
        kp=robot.H1.joint_array("kp").tolist(),
        kd=robot.H1.joint_array("kd").tolist(),
        torque_limit=robot.H1.joint_array("torque_limit").tolist(),
        joint_range=robot.H1.joint_array("range").tolist(),
        control_rate_hz=1.0 / env_cfg.policy_dt,
        policy_dt=float(env_cfg.policy_dt),
        physics_dt=float(env_cfg.sim.dt),
        decimation=int(env_cfg.sim.decimation),
        obs_formula=OBS_FORMULA,
        control=control_info(env_cfg),
        training=training_info(env_cfg, hand_goals),
        sim=sim_info(env_cfg),
        frames=frames_info(),
        env_cfg=to_dict(env_cfg),
    )


def checkpoint_iteration(ckpt) -> int:
    """PPO updates of a checkpoint: ``infos.warploco.state.updates`` when present (rsl-rl's ``iter``
    falls one behind per ``learn()`` chunk), else ``iter``."""
    if ckpt.state and "updates" in ckpt.state:
        return int(ckpt.state["updates"])
    return int(ckpt.data.get("iter", 0))


def policy_spec(ckpt, *, motions: str | os.PathLike | None = None) -> PolicySpec:
    """The (version-2) sidecar of a loaded checkpoint (``warploco.rl.checkpoint.Checkpoint``).

    ``motions``: the motion library the run trained with, for the hand-goal statistics (default: the
    checkpoint's recorded path, when that file exists here).
    """
    env = ckpt.env_cfg
    lib = motions if motions is not None else ckpt.meta.get("motions")
    return _spec(
        env,
        checkpoint=ckpt.path.name,
        iteration=checkpoint_iteration(ckpt),
        obs_normalization_in_model=bool(ckpt.runner_cfg.policy.obs_normalization),
        hand_goals=training_hand_goals(env, lib),
    )


def _read_json(x, what: str) -> tuple[dict, str]:
    if isinstance(x, dict):
        return x, what
    p = Path(x)
    try:
        return json.loads(p.read_text(encoding="utf-8"), parse_constant=_refuse_constant), str(p)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} {p} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{p}: not a strict-JSON {what} ({exc})") from None


def upgrade_sidecar(
    v1_json: dict | str | os.PathLike,
    config_json: dict | str | os.PathLike,
    *,
    motions: str | os.PathLike | None = None,
    hand_goals_note: str | None = None,
) -> dict[str, Any]:
    """A version-2 sidecar (a JSON-ready dict) from a version-1 one and the run folder's ``config.json``.

    The config (``{"train": TrainCfg dict, "seed": ...}``, as ``warploco train`` writes it) gives the
    env configuration: scales, command ranges, seed, sim settings; it must reproduce the v1 sidecar's
    observation scales/offsets and action scale (else ``ValueError``: another run's config). The
    iteration becomes the checkpoint's PPO update count, read from its name ``model_<updates>.pt``
    (train.py names checkpoints by updates; v1 recorded rsl-rl's lagging ``iter``).

    Args:
        v1_json: The version-1 sidecar (path or parsed dict).
        config_json: The run's ``config.json`` (path or parsed dict).
        motions: The run's motion library, for the hand-goal statistics (default: the path the config
            records, when it exists here; else the statistics are ``None`` with the source named).
    """
    import re

    from warploco.config import EnvCfg, from_dict

    v1, v1_name = _read_json(v1_json, "policy sidecar")
    cfg, cfg_name = _read_json(config_json, "run config")
    if v1.get("format") != FORMAT:
        raise ValueError(f"{v1_name}: field 'format': expected {FORMAT!r}")
    if v1.get("format_version") != 1:
        raise ValueError(f"{v1_name}: field 'format_version': expected 1 to upgrade, got {v1.get('format_version')!r}")
    train = cfg.get("train")
    if not isinstance(train, dict) or "env" not in train:
        raise ValueError(f"{cfg_name}: field 'train.env': expected the run's env config (a warploco config.json)")
    env = from_dict(EnvCfg, train["env"])
    env.validate()
    if "seed" in cfg and int(cfg["seed"]) != int(env.seed):
        raise ValueError(f"{cfg_name}: field 'seed' {cfg['seed']} differs from train.env.seed {env.seed}")
    m = re.fullmatch(r"model_(\d+)\.pt", str(v1.get("checkpoint", "")))
    iteration = int(m.group(1)) if m else int(v1["iteration"])
    lib = motions if motions is not None else cfg.get("motions")
    hand = training_hand_goals(env, lib)
    if motions is not None and cfg.get("motions") and str(motions) != str(cfg.get("motions")):
        hand["source"] += f"; the run trained with {cfg['motions']}"
    if hand_goals_note:
        hand["source"] += f"; {hand_goals_note}"
    policy = train.get("runner", {}).get("policy", {})
    spec = _spec(
        env,
        checkpoint=str(v1["checkpoint"]),
        iteration=iteration,
        obs_normalization_in_model=bool(v1.get("obs_normalization_in_model", policy.get("obs_normalization", True))),
        hand_goals=hand,
    )
    for key in ("obs_dim", "action_dim", "joint_names", "default_joint_pos", "kp", "kd", "torque_limit"):
        if v1.get(key) != getattr(spec, key):
            raise ValueError(f"{v1_name}: field {key!r} differs from what this code builds for {cfg_name}")
    for key in ("obs_scale", "obs_offset", "action_scale", "action_clip", "obs_clip", "policy_dt", "decimation"):
        a, b = np.asarray(v1.get(key), np.float64), np.asarray(getattr(spec, key), np.float64)
        if a.shape != b.shape or not np.allclose(a, b, rtol=0, atol=1e-9):
            raise ValueError(
                f"{v1_name}: field {key!r} differs from the env config in {cfg_name} (another run's config?)"
            )
    out = dataclasses.asdict(spec)
    out["upgraded_from"] = {"format_version": 1, "iteration_v1": v1.get("iteration"), "config": cfg_name}
    return out


def export_policy(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    *,
    torchscript: str | os.PathLike | None = None,
    sidecar: str | os.PathLike | None = None,
    motions: str | os.PathLike | None = None,
) -> PolicyExport:
    """Export a training checkpoint's actor to ONNX (``out``), TorchScript and a JSON sidecar.

    Args:
        checkpoint: A warploco training checkpoint (rsl-rl ``OnPolicyRunner.save`` + ``infos["warploco"]``).
        out: The ``.onnx`` file.
        torchscript: The TorchScript file (default: ``out`` with suffix ``.pt``).
        sidecar: The JSON sidecar (default: ``out`` with suffix ``.json``).
        motions: The run's motion library for the sidecar's hand-goal statistics (default: the
            checkpoint's recorded path when it exists).

    Returns: the written paths. Raises ``ValueError`` naming the file when the checkpoint is not a
    warploco policy (nothing is written then); every file goes through a temporary file and a rename.
    """
    import torch

    from warploco.rl.checkpoint import build_actor, load_checkpoint

    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"--out {out}: expected an .onnx file")
    ts = Path(torchscript) if torchscript is not None else out.with_suffix(".pt")
    side = Path(sidecar) if sidecar is not None else out.with_suffix(".json")
    if len({out.resolve(), ts.resolve(), side.resolve()}) != 3:
        raise ValueError(f"export paths must differ: {out}, {ts}, {side}")
    ckpt = load_checkpoint(checkpoint)
    actor = build_actor(ckpt, device="cpu")
    spec = policy_spec(ckpt, motions=motions)

    # all three are renamed only once all three are written (an error removes every temp file)
    with atomic_path(out) as onnx_tmp, atomic_path(ts) as ts_tmp, atomic_path(side) as side_tmp:
        onnx_model = actor.as_onnx(verbose=False).cpu().eval()
        dummy = torch.zeros(2, spec.obs_dim)
        with warnings.catch_warnings():  # torch's deprecation notices about TorchScript and pytree internals
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            _export_models(onnx_model, actor.as_jit().cpu().eval(), dummy, spec, onnx_tmp, ts_tmp)
        side_tmp.write_text(spec.to_json(), encoding="utf-8")
    return PolicyExport(onnx=out, torchscript=ts, sidecar=side)


def _export_models(onnx_model, jit_model, dummy, spec: PolicySpec, onnx_path: Path, ts_path: Path) -> None:
    """ONNX (torch.export-based exporter, free batch size, weights inside the file) and TorchScript."""
    import torch

    # The exporter logs its graph passes at INFO and missing optional torchvision ops at WARNING.
    quiet = [logging.getLogger(n) for n in ("onnx_ir", "onnxscript", "torch.onnx")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.ERROR)
    try:
        _onnx_export(torch, onnx_model, dummy, spec, onnx_path)
    finally:
        for lg, lvl in zip(quiet, levels, strict=True):
            lg.setLevel(lvl)
    torch.jit.script(jit_model).save(str(ts_path))


def _onnx_export(torch, onnx_model, dummy, spec: PolicySpec, onnx_path: Path) -> None:
    torch.onnx.export(
        onnx_model,
        (dummy,),
        str(onnx_path),
        input_names=[spec.model_input],
        output_names=[spec.model_output],
        dynamic_shapes=({0: torch.export.Dim("batch")},),
        opset_version=18,
        dynamo=True,
        external_data=False,
        verbose=False,
    )

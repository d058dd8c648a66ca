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
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from warploco.atomic import atomic_path

FORMAT = "warploco-policy"
"""Value of the sidecar's ``format`` field."""
FORMAT_VERSION = 1
"""Version of the sidecar layout."""

_OBS_DOC = {
    "base_ang_vel": ("rad/s", "pelvis angular velocity, body frame (MuJoCo free-joint qvel[3:6])"),
    "projected_gravity": ("-", "world (0, 0, -1) in the pelvis frame"),
    "joint_pos": ("rad", "joint angles minus the default pose, joint_names order"),
    "joint_vel": ("rad/s", "joint velocities, joint_names order"),
    "last_action": ("-", "previous action after clipping (non-finite entries zeroed)"),
    "command": (
        "m/s, rad/s, m",
        "goal: vx*, vy* (heading frame), yaw rate*, left hand xyz, right hand xyz (pelvis-relative, heading frame)",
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

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True) + "\n"


@dataclass(frozen=True)
class PolicyExport:
    """Paths written by :func:`export_policy`."""

    onnx: Path
    torchscript: Path
    sidecar: Path

    def paths(self) -> list[Path]:
        return [self.onnx, self.torchscript, self.sidecar]


def load_policy_spec(path: str | os.PathLike) -> PolicySpec:
    """Read a sidecar; ``ValueError`` naming the file and field when it is not one of this version."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy sidecar {path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a JSON policy sidecar ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: field 'format': expected {FORMAT!r}")
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: field 'format_version': expected {FORMAT_VERSION}, got {data.get('format_version')!r}"
        )
    names = {f.name for f in dataclasses.fields(PolicySpec)}
    missing, unknown = sorted(names - set(data)), sorted(set(data) - names)
    if missing or unknown:
        raise ValueError(f"{path}: missing fields {missing}, unknown fields {unknown}")
    return PolicySpec(**data)


def policy_spec(ckpt) -> PolicySpec:
    """The sidecar of a loaded checkpoint (``warploco.rl.checkpoint.Checkpoint``)."""
    from warploco import robot
    from warploco.kernels import commands, observations

    env = ckpt.env_cfg
    o = env.observations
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
    layout = [
        {"name": k, "start": v.start, "stop": v.stop, "unit": _OBS_DOC[k][0], "description": _OBS_DOC[k][1]}
        for k, v in sl.items()
    ]
    return PolicySpec(
        robot=robot.H1.name,
        checkpoint=ckpt.path.name,
        iteration=int(ckpt.data.get("iter", 0)),
        model_input="obs",
        model_output="actions",
        obs_normalization_in_model=bool(ckpt.runner_cfg.policy.obs_normalization),
        obs_dim=dim,
        obs_layout=layout,
        obs_scale=scale.tolist(),
        obs_offset=offset.tolist(),
        obs_clip=float(o.clip),
        command_layout={k: [v.start, v.stop] for k, v in commands.COMMAND_SLICES.items()},
        action_dim=robot.NUM_JOINTS,
        joint_names=list(robot.JOINT_NAMES),
        default_joint_pos=robot.H1.default_joint_pos.tolist(),
        action_scale=float(env.control.action_scale),
        action_clip=float(env.control.action_clip),
        kp=robot.H1.joint_array("kp").tolist(),
        kd=robot.H1.joint_array("kd").tolist(),
        torque_limit=robot.H1.joint_array("torque_limit").tolist(),
        joint_range=robot.H1.joint_array("range").tolist(),
        control_rate_hz=1.0 / env.policy_dt,
        policy_dt=float(env.policy_dt),
        physics_dt=float(env.sim.dt),
        decimation=int(env.sim.decimation),
    )


def export_policy(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    *,
    torchscript: str | os.PathLike | None = None,
    sidecar: str | os.PathLike | None = None,
) -> PolicyExport:
    """Export a training checkpoint's actor to ONNX (``out``), TorchScript and a JSON sidecar.

    Args:
        checkpoint: A warploco training checkpoint (rsl-rl ``OnPolicyRunner.save`` + ``infos["warploco"]``).
        out: The ``.onnx`` file.
        torchscript: The TorchScript file (default: ``out`` with suffix ``.pt``).
        sidecar: The JSON sidecar (default: ``out`` with suffix ``.json``).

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
    spec = policy_spec(ckpt)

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

"""What a user deploys, loaded and checked: an exported ONNX policy with its JSON sidecar, or a training
checkpoint's torch actor, behind one interface (:class:`DeployedPolicy`).

Both sources go through one code path: a :class:`~warploco.export.policy.PolicySpec` (the sidecar,
or the spec :func:`~warploco.export.policy.policy_spec` makes from the checkpoint) checked against the
robot, joint order and observation layout/scales this code builds (:func:`check_spec`), and an
``act(obs)`` that maps raw observations (B, obs_dim) float32 to the deterministic mean action
(B, action_dim) float32.

:func:`observation` is the deployer's formula from the sidecar alone,
``obs = clip((x - obs_offset) * obs_scale, -obs_clip, obs_clip)`` with ``x`` the raw quantities in
``obs_layout`` order (joint angles raw: the offset subtracts the default pose).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from warploco.export.policy import OBS_FORMULA, PolicySpec, load_policy_spec, obs_scale_offset

OBS_TERMS = ("base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "last_action", "command")
"""Raw quantities of the policy observation, in layout order."""


def _obs_cfg_of(spec: PolicySpec):
    """The ``ObservationCfg`` whose scales the sidecar's per-entry scales state (first entry of each block)."""
    from warploco.config import ObservationCfg
    from warploco.kernels import observations

    sl = observations.POLICY_SLICES
    s = spec.obs_scale
    cmd = sl["command"].start
    return ObservationCfg(
        ang_vel_scale=float(s[sl["base_ang_vel"].start]),
        joint_pos_scale=float(s[sl["joint_pos"].start]),
        joint_vel_scale=float(s[sl["joint_vel"].start]),
        command_scale=(float(s[cmd]), float(s[cmd + 1]), float(s[cmd + 2]), float(s[cmd + 3])),
        clip=float(spec.obs_clip),
    )


def check_spec(spec: PolicySpec, where: str | os.PathLike) -> None:
    """``ValueError`` naming ``where`` and the field when the sidecar is not one this code can drive:
    another robot, joint order, action size, observation layout, scales/offsets structure or formula,
    command layout, or malformed control arrays."""
    from warploco import robot
    from warploco.kernels import commands, observations

    def bad(field: str, got, want) -> ValueError:
        return ValueError(f"{where}: field {field!r} is {got!r}, this code builds {want!r}")

    if spec.robot != robot.H1.name:
        raise bad("robot", spec.robot, robot.H1.name)
    if list(spec.joint_names) != list(robot.JOINT_NAMES):
        raise bad("joint_names", spec.joint_names, list(robot.JOINT_NAMES))
    if spec.action_dim != robot.NUM_JOINTS:
        raise bad("action_dim", spec.action_dim, robot.NUM_JOINTS)
    if spec.obs_dim != observations.POLICY_OBS_DIM:
        raise bad("obs_dim", spec.obs_dim, observations.POLICY_OBS_DIM)
    got_layout = [(b.get("name"), b.get("start"), b.get("stop")) for b in spec.obs_layout]
    want_layout = [(k, v.start, v.stop) for k, v in observations.POLICY_SLICES.items()]
    if got_layout != want_layout:
        raise bad("obs_layout", got_layout, want_layout)
    want_cmd = {k: [v.start, v.stop] for k, v in commands.COMMAND_SLICES.items()}
    if {k: list(v) for k, v in spec.command_layout.items()} != want_cmd:
        raise bad("command_layout", spec.command_layout, want_cmd)
    if spec.obs_formula is not None and spec.obs_formula != OBS_FORMULA:
        raise bad("obs_formula", spec.obs_formula, OBS_FORMULA)
    for name, n in (("obs_scale", spec.obs_dim), ("obs_offset", spec.obs_dim)):
        v = np.asarray(getattr(spec, name), np.float64)
        if v.shape != (n,) or not np.isfinite(v).all():
            raise ValueError(f"{where}: field {name!r} must be {n} finite numbers, got shape {v.shape}")
    if not (isinstance(spec.obs_clip, (int, float)) and spec.obs_clip > 0 and math.isfinite(spec.obs_clip)):
        raise ValueError(f"{where}: field 'obs_clip' must be a finite number > 0, got {spec.obs_clip!r}")
    want_scale, want_offset = obs_scale_offset(_obs_cfg_of(spec))
    for name, got, want in (("obs_offset", spec.obs_offset, want_offset), ("obs_scale", spec.obs_scale, want_scale)):
        err = np.abs(np.asarray(got, np.float64) - want)
        if err.max() > 1e-6:
            i = int(err.argmax())
            block = next(k for k, v in observations.POLICY_SLICES.items() if v.start <= i < v.stop)
            raise ValueError(
                f"{where}: field {name!r}[{i}] ({block}) is {got[i]!r}, this code's observation layout has "
                f"{float(want[i])!r} there (kernels/observations.py)"
            )
    for name in ("default_joint_pos", "kp", "kd", "torque_limit"):
        v = np.asarray(getattr(spec, name), np.float64)
        if v.shape != (robot.NUM_JOINTS,) or not np.isfinite(v).all():
            raise ValueError(f"{where}: field {name!r} must be {robot.NUM_JOINTS} finite numbers, got shape {v.shape}")
    if not np.allclose(spec.default_joint_pos, robot.H1.default_joint_pos, rtol=0, atol=1e-9):
        raise bad("default_joint_pos", spec.default_joint_pos, robot.H1.default_joint_pos.tolist())
    for name in ("action_scale", "action_clip", "policy_dt", "physics_dt"):
        v = getattr(spec, name)
        if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
            raise ValueError(f"{where}: field {name!r} must be a finite number > 0, got {v!r}")
    if not (isinstance(spec.decimation, int) and spec.decimation >= 1):
        raise ValueError(f"{where}: field 'decimation' must be an integer >= 1, got {spec.decimation!r}")
    if abs(spec.physics_dt * spec.decimation - spec.policy_dt) > 1e-9:
        raise ValueError(
            f"{where}: field 'policy_dt' {spec.policy_dt} != physics_dt {spec.physics_dt} "
            f"x decimation {spec.decimation}"
        )


def observation(
    spec: PolicySpec,
    base_ang_vel: np.ndarray,
    projected_gravity: np.ndarray,
    joint_pos: np.ndarray,
    joint_vel: np.ndarray,
    last_action: np.ndarray,
    command: np.ndarray,
) -> np.ndarray:
    """The policy observation from the sidecar alone: ``clip((x - obs_offset) * obs_scale, -obs_clip, obs_clip)``.

    Args:
        spec: The sidecar.
        base_ang_vel: pelvis angular velocity, pelvis body frame [rad/s]. Shape: (B, 3).
        projected_gravity: world (0, 0, -1) in the pelvis body frame. Shape: (B, 3).
        joint_pos: raw joint angles q [rad], ``joint_names`` order (not minus the default pose). Shape: (B, A).
        joint_vel: joint velocities [rad/s]. Shape: (B, A).
        last_action: the previous step's processed action (0 at the first step). Shape: (B, A).
        command: goal (vx*, vy*, yaw*, p_L*, p_R*). Shape: (B, 9).

    Returns: Shape (B, obs_dim) float32.
    """
    parts = dict(
        base_ang_vel=base_ang_vel,
        projected_gravity=projected_gravity,
        joint_pos=joint_pos,
        joint_vel=joint_vel,
        last_action=last_action,
        command=command,
    )
    blocks = {b["name"]: b for b in spec.obs_layout}
    b0 = None
    cols = []
    for name in OBS_TERMS:
        x = np.asarray(parts[name], np.float64)
        width = blocks[name]["stop"] - blocks[name]["start"]
        if x.ndim != 2 or x.shape[1] != width or (b0 is not None and x.shape[0] != b0):
            raise ValueError(f"observation: {name} has shape {x.shape}, expected (B, {width})")
        b0 = x.shape[0]
        cols.append(x)
    x = np.concatenate(cols, axis=1)
    clip = float(spec.obs_clip)
    obs = (x - np.asarray(spec.obs_offset)) * np.asarray(spec.obs_scale)
    return np.clip(obs, -clip, clip).astype(np.float32)


class DeployedPolicy:
    """A deployed policy: its checked sidecar (:attr:`spec`) and ``act(obs) -> mean action``.

    Build it with :meth:`from_onnx` (onnxruntime, CPU) or :meth:`from_checkpoint` (torch actor).
    """

    def __init__(self, spec: PolicySpec, act_fn: Callable[[np.ndarray], np.ndarray], *, source: Path, kind: str):
        check_spec(spec, source)
        self.spec = spec
        self.source = Path(source)
        self.kind = kind
        """``"onnx"`` or ``"checkpoint"``."""
        self._act = act_fn

    def __repr__(self) -> str:
        return f"DeployedPolicy({self.kind}: {self.source})"

    @property
    def train_seed(self) -> int | None:
        """The training seed the sidecar records (``training.seed``; None in a version-1 sidecar)."""
        t = self.spec.training or {}
        return int(t["seed"]) if t.get("seed") is not None else None

    def env_cfg(self):
        """The training env's ``EnvCfg`` (sidecar field ``env_cfg``), to rebuild the MuJoCo Warp env."""
        from warploco.config import EnvCfg, from_dict

        if self.spec.env_cfg is None:
            raise ValueError(
                f"{self.source}: its sidecar has no 'env_cfg' (an older export): export the checkpoint again "
                "or upgrade the sidecar with warploco.export.policy.upgrade_sidecar(sidecar, RUN/config.json)"
            )
        return from_dict(EnvCfg, self.spec.env_cfg)

    def torch_callable(self, device: str):
        """``fn(TensorDict with "policy") -> actions`` on ``device`` (the warp engine's actor interface;
        the model itself runs here, on the CPU)."""
        import torch

        def act(td):
            return torch.as_tensor(self.act(td["policy"].detach().cpu().numpy()), device=device)

        return act

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic mean action. ``obs``: (B, obs_dim) float32 raw observation -> (B, action_dim) float32."""
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[1] != self.spec.obs_dim:
            raise ValueError(f"act: obs has shape {obs.shape}, expected (B, {self.spec.obs_dim})")
        out = np.asarray(self._act(np.ascontiguousarray(obs, dtype=np.float32)), np.float32)
        if out.shape != (obs.shape[0], self.spec.action_dim):
            raise ValueError(
                f"{self.source}: the model returned shape {out.shape}, expected {(obs.shape[0], self.spec.action_dim)}"
            )
        return out

    @classmethod
    def from_onnx(cls, path: str | os.PathLike, sidecar: str | os.PathLike | None = None) -> DeployedPolicy:
        """Load an exported ONNX policy and its sidecar (default: ``path`` with suffix ``.json``, the file
        ``warploco export-policy`` writes next to it). The sidecar is required; its model input/output
        names and sizes must match the ONNX graph's. Raises ``ValueError`` / ``FileNotFoundError``
        naming the file and field."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ONNX policy {path} does not exist")
        side = Path(sidecar) if sidecar is not None else path.with_suffix(".json")
        if not side.is_file():
            raise ValueError(
                f"{path}: its sidecar {side} does not exist (warploco export-policy writes it next to the .onnx; "
                "pass the sidecar path if it lies elsewhere)"
            )
        spec = load_policy_spec(side)
        check_spec(spec, side)
        try:
            import onnxruntime as ort
        except ImportError:  # pragma: no cover - onnxruntime is a dependency of the deploy path
            raise ValueError(f"{path}: loading an ONNX policy needs onnxruntime (pip install onnxruntime)") from None
        try:
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = 1
            opts.inter_op_num_threads = 1
            sess = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for a broken file
            raise ValueError(f"{path}: not an ONNX model onnxruntime can load ({type(exc).__name__}: {exc})") from None
        _check_onnx_io(sess, spec, path, side)
        name_in, name_out = spec.model_input, spec.model_output

        def act(obs: np.ndarray) -> np.ndarray:
            return sess.run([name_out], {name_in: obs})[0]

        return cls(spec, act, source=path, kind="onnx")

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, *, motions: str | os.PathLike | None = None) -> DeployedPolicy:
        """Wrap a training checkpoint's torch actor (``warploco.rl.checkpoint.build_actor``) with the sidecar
        :func:`~warploco.export.policy.policy_spec` makes from it (``motions``: see there)."""
        import torch
        from tensordict import TensorDict

        from warploco.export.policy import policy_spec
        from warploco.rl.checkpoint import build_actor, load_checkpoint

        ckpt = load_checkpoint(path, device="cpu")
        actor = build_actor(ckpt, device="cpu")
        spec = policy_spec(ckpt, motions=motions)

        def act(obs: np.ndarray) -> np.ndarray:
            # one torch thread, as the ONNX session (a batch of <= 1000 small rows: threads only contend;
            # measured 0.8 ms vs 33 ms per call on 2 busy cores); the caller's setting is restored
            threads = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                with torch.inference_mode():
                    td = TensorDict({"policy": torch.from_numpy(obs)}, batch_size=[obs.shape[0]])
                    return actor(td).numpy()
            finally:
                torch.set_num_threads(threads)

        return cls(spec, act, source=Path(path), kind="checkpoint")


def _check_onnx_io(sess, spec: PolicySpec, path: Path, side: Path) -> None:
    ins, outs = sess.get_inputs(), sess.get_outputs()
    if [i.name for i in ins] != [spec.model_input]:
        raise ValueError(
            f"{path}: ONNX inputs {[i.name for i in ins]} disagree with the sidecar {side.name}: "
            f"field 'model_input' is {spec.model_input!r}"
        )
    if [o.name for o in outs] != [spec.model_output]:
        raise ValueError(
            f"{path}: ONNX outputs {[o.name for o in outs]} disagree with the sidecar {side.name}: "
            f"field 'model_output' is {spec.model_output!r}"
        )
    for what, node, dim, field in (
        ("input", ins[0], spec.obs_dim, "obs_dim"),
        ("output", outs[0], spec.action_dim, "action_dim"),
    ):
        shape = list(node.shape)
        if len(shape) != 2 or shape[1] != dim:
            raise ValueError(
                f"{path}: ONNX {what} {node.name!r} has shape {shape}, the sidecar {side.name} says "
                f"(batch, {dim}) (field {field!r})"
            )

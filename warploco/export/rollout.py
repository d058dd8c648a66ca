"""The rollout file: recorded H1 episodes (``warploco eval --record``), one versioned ``.npz``.

It is what the USD export and the video renderer read. Frame ``t`` holds the state *before* the
policy step ``t`` (``qpos``/``qvel``), the goal in force and the action the policy took from that
state; ``done[t, e]`` is true when env ``e``'s episode ended in step ``t`` (frame ``t + 1`` of that
env is then the first state of a new episode). Fields (T frames, E recorded envs, B bodies):

==================  ===============  ===========================================================
``format``          ()               :data:`FORMAT` (``"warploco-rollout"``)
``format_version``  ()               :data:`FORMAT_VERSION`
``fps``             ()               frame rate [Hz] (the policy rate, 50)
``joint_names``     (19,)            :data:`warploco.robot.JOINT_NAMES` (order of ``action``, ``qpos[7:]``)
``body_names``      (B,)             MuJoCo body names of the robot (world body excluded), model order
``env_ids``         (E,) int64       index of each recorded env in the batch it came from
``qpos``            (T, E, 26)       MuJoCo qpos: root position [m], root quaternion (w, x, y, z),
                                     joint angles [rad]
``qvel``            (T, E, 25)       MuJoCo qvel: root linear velocity (world) [m/s], root angular
                                     velocity (body frame) [rad/s], joint velocities [rad/s]
``command``         (T, E, 9)        goal, layout of :mod:`warploco.kernels.commands`: vx*, vy*
                                     [m/s] and yaw rate* [rad/s] (heading frame), left and right
                                     hand targets [m] (pelvis-relative, heading frame)
``action``          (T, E, 19)       policy action (before scaling) [-]
``done``            (T, E) bool      the episode ended in this step
``body_pos``        (T, E, B, 3)     world body positions [m]: C MuJoCo ``mj_kinematics`` of ``qpos``
``body_quat``       (T, E, B, 4)     world body orientations (w, x, y, z), same source
``hand_target_w``   (T, E, 2, 3)     world positions [m] of the left / right hand targets
==================  ===============  ===========================================================

Positions are float64 so that the poses equal MuJoCo's forward kinematics of the stored ``qpos``
exactly; the file is written to a temporary file and renamed, so it is never left half-written.
"""

from __future__ import annotations

import functools
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warploco.atomic import atomic_path
from warploco.imitation.motion_lib import heading
from warploco.robot import JOINT_NAMES, NUM_JOINTS

FORMAT = "warploco-rollout"
"""Value of the ``format`` field."""
FORMAT_VERSION = 1
"""Version of the layout above; :func:`load_rollout` refuses any other."""
NQ = 7 + NUM_JOINTS
"""qpos entries of the H1 (free joint + hinges)."""
NV = 6 + NUM_JOINTS
"""qvel entries of the H1."""
COMMAND_DIM = 9
"""Entries of a goal row (``warploco.kernels.commands.COMMAND_DIM``)."""
REQUIRED_FIELDS = (
    "format",
    "format_version",
    "fps",
    "joint_names",
    "body_names",
    "env_ids",
    "qpos",
    "qvel",
    "command",
    "action",
    "done",
    "body_pos",
    "body_quat",
    "hand_target_w",
)
"""Fields every rollout file has."""


class RolloutError(ValueError):
    """A rollout file or array that does not have the layout of this module (names file and field)."""


@dataclass(frozen=True, kw_only=True)
class Rollout:
    """A loaded rollout file (see the module docstring for the fields; T frames, E envs, B bodies)."""

    path: Path | None
    """The file it came from (None when built in memory)."""
    fps: float
    """Frame rate [Hz]."""
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    env_ids: np.ndarray
    """(E,) int64."""
    qpos: np.ndarray
    """(T, E, 26) float64."""
    qvel: np.ndarray
    """(T, E, 25) float64."""
    command: np.ndarray
    """(T, E, 9) float64."""
    action: np.ndarray
    """(T, E, 19) float64."""
    done: np.ndarray
    """(T, E) bool."""
    body_pos: np.ndarray
    """(T, E, B, 3) float64 [m], world."""
    body_quat: np.ndarray
    """(T, E, B, 4) float64 (w, x, y, z), world."""
    hand_target_w: np.ndarray
    """(T, E, 2, 3) float64 [m], world."""

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def num_envs(self) -> int:
        return int(self.qpos.shape[1])

    @property
    def duration(self) -> float:
        """Seconds covered by the frames (``num_frames / fps``)."""
        return self.num_frames / self.fps

    def body_index(self, name: str) -> int:
        """Column of body ``name`` in ``body_pos`` / ``body_quat``; ``RolloutError`` if absent."""
        try:
            return self.body_names.index(name)
        except ValueError:
            raise RolloutError(f"{self.path or 'rollout'}: field 'body_names': no body {name!r}") from None


@functools.cache
def default_model():
    """The C MuJoCo model rollouts are recorded with: ``compile_model`` of the H1 with its scene."""
    from warploco.robot import SpecOptions, compile_model

    return compile_model(options=SpecOptions(scene=True))


def robot_body_names(model) -> tuple[str, ...]:
    """MuJoCo body names of ``model`` without the world body, in model order."""
    import mujoco

    return tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, model.nbody))


def forward_kinematics(model, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World body poses of every qpos row by C MuJoCo ``mj_kinematics``.

    Args:
        model: C MuJoCo ``MjModel``.
        qpos: (..., nq) positions.

    Returns: ``(pos, quat)``, shapes (..., nbody - 1, 3) [m] and (..., nbody - 1, 4) (w, x, y, z),
    float64, the world body excluded.
    """
    import mujoco

    qpos = np.asarray(qpos, dtype=np.float64)
    flat = qpos.reshape(-1, qpos.shape[-1])
    nb = model.nbody - 1
    pos = np.empty((flat.shape[0], nb, 3))
    quat = np.empty((flat.shape[0], nb, 4))
    d = mujoco.MjData(model)
    for i, q in enumerate(flat):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        pos[i] = d.xpos[1:]
        quat[i] = d.xquat[1:]
    return pos.reshape(*qpos.shape[:-1], nb, 3), quat.reshape(*qpos.shape[:-1], nb, 4)


def hand_targets_world(qpos: np.ndarray, command: np.ndarray) -> np.ndarray:
    """World positions of the commanded hand targets.

    A target is stored relative to the pelvis (``qpos[0:3]``) in the pelvis heading frame (yaw of
    the pelvis x axis, as ``warploco.kernels.math.yaw_of``): ``p_w = root + Rz(yaw) p_rel``.

    Args:
        qpos: (..., 26) positions.
        command: (..., 9) goals (hand targets at ``[3:6]``, ``[6:9]``).

    Returns: (..., 2, 3) [m], left hand then right hand.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    command = np.asarray(command, dtype=np.float64)
    q = qpos[..., 3:7] / np.linalg.norm(qpos[..., 3:7], axis=-1, keepdims=True)
    yaw = heading(q)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    rel = command[..., 3:9].reshape(*command.shape[:-1], 2, 3)
    out = np.empty_like(rel)
    out[..., 0] = c * rel[..., 0] - s * rel[..., 1]
    out[..., 1] = s * rel[..., 0] + c * rel[..., 1]
    out[..., 2] = rel[..., 2]
    return out + qpos[..., None, 0:3]


def write_rollout(
    path: str | os.PathLike,
    *,
    qpos: np.ndarray,
    qvel: np.ndarray,
    command: np.ndarray,
    action: np.ndarray,
    done: np.ndarray,
    env_ids: Sequence[int] | np.ndarray,
    fps: float = 50.0,
    model=None,
) -> Path:
    """Write a rollout file (module docstring) atomically; body poses come from ``model``'s FK.

    Args:
        path: Output ``.npz`` file (its folder is created).
        qpos: (T, E, 26) positions (any float dtype; stored as float64).
        qvel: (T, E, 25) velocities.
        command: (T, E, 9) goals.
        action: (T, E, 19) actions.
        done: (T, E) episode-ended flags.
        env_ids: (E,) index of each recorded env in its batch.
        fps: Frame rate [Hz].
        model: C MuJoCo model of the robot (default :func:`default_model`).

    Returns: ``path``. Raises :class:`RolloutError` (a ``ValueError``) for inconsistent arrays;
    nothing is written then.
    """
    path = Path(path)
    model = default_model() if model is None else model
    arrays = {
        "qpos": np.asarray(qpos, dtype=np.float64),
        "qvel": np.asarray(qvel, dtype=np.float64),
        "command": np.asarray(command, dtype=np.float64),
        "action": np.asarray(action, dtype=np.float64),
        "done": np.asarray(done, dtype=bool),
        "env_ids": np.asarray(env_ids, dtype=np.int64),
    }
    if model.nq != NQ or model.nv != NV:
        raise RolloutError(f"{path}: model has nq={model.nq}, nv={model.nv}; expected the H1's {NQ}, {NV}")
    _check_arrays(str(path), arrays, fps)
    pos, quat = forward_kinematics(model, arrays["qpos"])
    arrays.update(
        format=np.array(FORMAT),
        format_version=np.int64(FORMAT_VERSION),
        fps=np.float64(fps),
        joint_names=np.array(JOINT_NAMES),
        body_names=np.array(robot_body_names(model)),
        body_pos=pos,
        body_quat=quat,
        hand_target_w=hand_targets_world(arrays["qpos"], arrays["command"]),
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **{k: arrays[k] for k in REQUIRED_FIELDS})
    return path


def load_rollout(path: str | os.PathLike, *, required_bodies: Sequence[str] | None = None) -> Rollout:
    """Read and validate a rollout file.

    Args:
        path: The ``.npz`` file.
        required_bodies: Body names the caller needs (default: every body of
            :data:`warploco.robot.H1`).

    Raises:
        FileNotFoundError: no such file.
        RolloutError: (a ``ValueError``) not a rollout file, another ``format_version``, a missing
            field or body, zero frames or envs, shapes that disagree, non-finite values; the
            message names the file and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rollout file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise RolloutError(f"{path}: not a rollout .npz file ({exc})") from None
    where = str(path)
    fmt = data.get("format")
    if fmt is None or fmt.shape != () or str(fmt) != FORMAT:
        raise RolloutError(f"{where}: field 'format': expected {FORMAT!r}, got {None if fmt is None else str(fmt)!r}")
    version = data.get("format_version")
    if version is None or version.shape != () or version.dtype.kind not in "iu" or int(version) != FORMAT_VERSION:
        got = None if version is None else version.tolist()
        raise RolloutError(f"{where}: field 'format_version': expected {FORMAT_VERSION}, got {got!r}")
    missing = [k for k in REQUIRED_FIELDS if k not in data]
    if missing:
        raise RolloutError(f"{where}: missing field(s) {', '.join(map(repr, missing))}")
    fps = data["fps"]
    if fps.shape != () or fps.dtype.kind not in "fiu":
        raise RolloutError(f"{where}: field 'fps': expected a number, got {fps!r}")
    names = {}
    for key in ("joint_names", "body_names"):
        a = data[key]
        if a.ndim != 1 or a.dtype.kind != "U":
            raise RolloutError(f"{where}: field {key!r}: expected a 1-D array of strings, got {a.dtype} {a.shape}")
        names[key] = tuple(str(s) for s in a)
    if names["joint_names"] != JOINT_NAMES:
        raise RolloutError(f"{where}: field 'joint_names': expected the H1 joints {JOINT_NAMES}")
    if required_bodies is None:
        from warploco.robot import H1

        required_bodies = H1.body_names
    absent = [n for n in required_bodies if n not in names["body_names"]]
    if absent:
        raise RolloutError(f"{where}: field 'body_names': missing bodies {', '.join(absent)}")
    arrays = {k: data[k] for k in ("qpos", "qvel", "command", "action", "done", "env_ids")}
    for k in ("qpos", "qvel", "command", "action"):
        if arrays[k].dtype.kind != "f":
            raise RolloutError(f"{where}: field {k!r}: expected floats, got {arrays[k].dtype}")
    if arrays["done"].dtype != bool:
        raise RolloutError(f"{where}: field 'done': expected bool, got {arrays['done'].dtype}")
    if arrays["env_ids"].dtype.kind not in "iu":
        raise RolloutError(f"{where}: field 'env_ids': expected integers, got {arrays['env_ids'].dtype}")
    _check_arrays(where, arrays, float(fps))
    t, e = arrays["qpos"].shape[:2]
    b = len(names["body_names"])
    for key, shape in (("body_pos", (t, e, b, 3)), ("body_quat", (t, e, b, 4)), ("hand_target_w", (t, e, 2, 3))):
        a = data[key]
        if a.shape != shape or a.dtype.kind != "f":
            raise RolloutError(f"{where}: field {key!r}: expected float shape {shape}, got {a.dtype} {a.shape}")
        if not np.isfinite(a).all():
            raise RolloutError(f"{where}: field {key!r}: contains NaN or Inf")
    return Rollout(
        path=path,
        fps=float(fps),
        joint_names=names["joint_names"],
        body_names=names["body_names"],
        env_ids=arrays["env_ids"].astype(np.int64),
        qpos=arrays["qpos"].astype(np.float64),
        qvel=arrays["qvel"].astype(np.float64),
        command=arrays["command"].astype(np.float64),
        action=arrays["action"].astype(np.float64),
        done=arrays["done"],
        body_pos=data["body_pos"].astype(np.float64),
        body_quat=data["body_quat"].astype(np.float64),
        hand_target_w=data["hand_target_w"].astype(np.float64),
    )


def _check_arrays(where: str, a: dict[str, np.ndarray], fps: float) -> None:
    """Shapes, frame/env counts and finiteness of the per-frame arrays; ``RolloutError`` naming the field."""
    if not (np.isfinite(fps) and fps > 0):
        raise RolloutError(f"{where}: field 'fps': expected a frame rate > 0 Hz, got {fps}")
    qpos = a["qpos"]
    if qpos.ndim != 3 or qpos.shape[2] != NQ:
        raise RolloutError(f"{where}: field 'qpos': expected shape (T, E, {NQ}), got {qpos.shape}")
    t, e = qpos.shape[:2]
    if t == 0:
        raise RolloutError(f"{where}: field 'qpos': zero frames (expected T >= 1)")
    if e == 0:
        raise RolloutError(f"{where}: field 'qpos': zero envs (expected E >= 1)")
    for key, shape in (
        ("qvel", (t, e, NV)),
        ("command", (t, e, COMMAND_DIM)),
        ("action", (t, e, NUM_JOINTS)),
        ("done", (t, e)),
        ("env_ids", (e,)),
    ):
        if a[key].shape != shape:
            raise RolloutError(f"{where}: field {key!r}: expected shape {shape} (T, E from qpos), got {a[key].shape}")
    for key in ("qpos", "qvel", "command", "action"):
        if not np.isfinite(a[key]).all():
            raise RolloutError(f"{where}: field {key!r}: contains NaN or Inf")
    norms = np.linalg.norm(qpos[..., 3:7], axis=-1)
    if not (norms > 1e-6).all():
        raise RolloutError(f"{where}: field 'qpos': root quaternion qpos[..., 3:7] of zero length")

"""The SMPL / SMPL-H body skeleton (first 22 joints), its forward kinematics, and `HumanMotion`.

Frames and units:

- **SMPL frame** (the body model's own): y up, +x the subject's left, +z forward, metres. Joint
  offsets and local joint rotations are expressed in it (the rest pose is a T-pose, arms along
  ±x, every local rotation the identity).
- **World frame** (AMASS): z up, metres. The AMASS root orientation already contains the
  y-up -> z-up rotation, so FK applies ``root_orient`` directly to SMPL-frame offsets.
- **Robot-like frame** (used by `rest_pose_positions`): z up, x forward, y left:
  ``(x, y, z) = (z_s, x_s, y_s)``. A subject standing upright facing world +x has the root
  orientation `SMPL_TO_ROBOT` (a rotation, det +1).

AMASS semantics (see shared/reference/README.md): the pelvis world position is ``trans + J0``,
where ``J0`` is the pelvis offset from the body-model origin (SMPL frame, added without rotation),
and the root rotation pivots about ``J0``.

The neutral mean-shape skeleton is embedded (`NEUTRAL_OFFSETS`), so no licensed file is needed; a
user-supplied SMPL-H / SMPL-X body-model ``.npz`` gives the exact skeleton for given betas
(`Skeleton.from_body_model`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warploco import rotations as rot

NUM_JOINTS = 22
"""Body joints used: pelvis + 21 (the SMPL-H hands and SMPL-X face joints are ignored)."""

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
"""The 22 SMPL body joints in the body model's order (index = joint id)."""

SMPL_PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
"""Parent joint id of each joint (-1 for the pelvis). Parents precede children."""

JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}
"""Joint name -> index."""

NEUTRAL_OFFSETS: np.ndarray = np.array(
    [
        [-0.00179506, -0.22333345, 0.02821913],  # pelvis (from the body origin)
        [0.06951974, -0.09140623, -0.00681534],  # left_hip
        [-0.06767048, -0.09052168, -0.00431982],  # right_hip
        [-0.00253286, 0.10896323, -0.02669631],  # spine1
        [0.03427655, -0.3751986, -0.0044958],  # left_knee
        [-0.03829005, -0.38256901, -0.00885003],  # right_knee
        [0.00548703, 0.13518043, 0.00109247],  # spine2
        [-0.0135957, -0.39796036, -0.04369333],  # left_ankle
        [0.01577377, -0.39841465, -0.0423118],  # right_ankle
        [0.001457, 0.05292223, 0.02542457],  # spine3
        [0.02635814, -0.05579088, 0.1192884],  # left_foot
        [-0.02537175, -0.04814396, 0.12334795],  # right_foot
        [-0.00277839, 0.21387036, -0.04285703],  # neck
        [0.07884474, 0.1217493, -0.03408961],  # left_collar
        [-0.08175919, 0.11883283, -0.03861529],  # right_collar
        [0.00515184, 0.06496961, 0.05134897],  # head
        [0.09097693, 0.0304689, -0.00886815],  # left_shoulder
        [-0.09601238, 0.03255117, -0.00914307],  # right_shoulder
        [0.25961225, -0.01277206, -0.02745644],  # left_elbow
        [-0.25374196, -0.01332922, -0.02140098],  # right_elbow
        [0.24923363, 0.00898603, -0.00117092],  # left_wrist
        [-0.25529808, 0.00777229, -0.00555919],  # right_wrist
    ],
    dtype=np.float64,
)
"""Neutral mean-shape (betas = 0) rest offsets from the parent joint, (22, 3) m, SMPL frame.
Row 0 is the pelvis offset from the body-model origin (J0). Read-only."""
NEUTRAL_OFFSETS.setflags(write=False)

SMPL_TO_ROBOT: np.ndarray = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""(3, 3) rotation taking SMPL-frame vectors to the robot-like frame: (x, y, z) = (z_s, x_s, y_s).
As a root orientation it makes the rest pose stand upright facing world +x."""
SMPL_TO_ROBOT.setflags(write=False)


class BodyModelError(ValueError):
    """A body-model ``.npz`` is unreadable or lacks / misshapes a field (message names both)."""


def _check_parents(parents: np.ndarray) -> np.ndarray:
    parents = np.asarray(parents, dtype=np.int64)
    if parents.shape != (NUM_JOINTS,) or parents[0] != -1 or np.any(parents[1:] >= np.arange(1, NUM_JOINTS)):
        raise ValueError(f"parents must be ({NUM_JOINTS},) with parents[0] = -1 and parents[i] < i, got {parents}")
    return parents


@dataclass
class Skeleton:
    """A 22-joint SMPL skeleton in its rest pose.

    Attributes:
        offsets: (22, 3) m, SMPL frame. ``offsets[0]`` is J0 (pelvis from the body origin);
            ``offsets[i]`` (i >= 1) is joint i's rest position minus its parent's.
        parents: (22,) int, parent index of each joint (-1 for the pelvis).
    """

    offsets: np.ndarray
    parents: np.ndarray = field(default_factory=lambda: np.array(SMPL_PARENTS, dtype=np.int64))

    def __post_init__(self) -> None:
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        if self.offsets.shape != (NUM_JOINTS, 3) or not np.all(np.isfinite(self.offsets)):
            raise ValueError(f"Skeleton.offsets must be finite ({NUM_JOINTS}, 3), got shape {self.offsets.shape}")
        self.parents = _check_parents(self.parents)

    @classmethod
    def neutral(cls) -> Skeleton:
        """The embedded neutral mean-shape skeleton (`NEUTRAL_OFFSETS`)."""
        return cls(offsets=NEUTRAL_OFFSETS.copy())

    @classmethod
    def from_joints(cls, joints: np.ndarray) -> Skeleton:
        """Skeleton from rest joint positions (22, 3) m in the SMPL frame (relative to the origin)."""
        joints = np.asarray(joints, dtype=np.float64)
        parents = np.array(SMPL_PARENTS)
        offsets = joints.copy()
        offsets[1:] = joints[1:] - joints[parents[1:]]
        return cls(offsets=offsets)

    @classmethod
    def from_body_model(cls, npz_path: str | Path, betas: np.ndarray | None = None) -> Skeleton:
        """The exact rest skeleton of a user-supplied SMPL-H / SMPL-X body model for ``betas``.

        ``J = J_regressor @ (v_template + shapedirs @ betas)``, first 22 joints; offsets from
        the parents. Nothing is unpickled, so ``J_regressor`` must be a dense array (convert a
        scipy-sparse regressor with ``.toarray()`` before saving).

        Args:
            npz_path: ``.npz`` with ``J_regressor`` (J, V), J >= 22; ``v_template`` (V, 3) m;
                ``shapedirs`` (V, 3, B); optionally ``kintree_table`` (2, J), checked against
                `SMPL_PARENTS`.
            betas: (n,) shape coefficients (default zeros). The first ``min(n, B)`` are used;
                coefficients beyond B must be 0.

        Raises:
            BodyModelError: unreadable file, missing key, wrong shape, non-finite values,
                a pickled (object) field, an incompatible kinematic tree, or betas beyond B.
        """
        path = Path(npz_path)

        def fail(fld: str, msg: str) -> BodyModelError:
            return BodyModelError(f"{path}: body model field '{fld}': {msg}")

        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # zipfile / OS / format errors
            raise fail("<file>", f"cannot read as .npz ({type(exc).__name__}: {exc})") from exc
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise fail("<file>", "expected an .npz archive, got a single array")
        with data:
            arrays = {}
            for key in ("J_regressor", "v_template", "shapedirs", "kintree_table"):
                if key not in data.files:
                    if key == "kintree_table":
                        continue
                    raise fail(key, f"missing (keys present: {sorted(data.files)})")
                try:
                    arrays[key] = np.asarray(data[key])
                except Exception as exc:
                    raise fail(
                        key, f"unreadable ({type(exc).__name__}: {exc}); expected a dense numeric array"
                    ) from exc
                if arrays[key].dtype.kind not in "fiu":
                    raise fail(key, f"expected a numeric array, got dtype {arrays[key].dtype}")
        jreg, vt, sd = arrays["J_regressor"], arrays["v_template"], arrays["shapedirs"]
        if vt.ndim != 2 or vt.shape[1] != 3:
            raise fail("v_template", f"expected shape (V, 3), got {vt.shape}")
        nv = vt.shape[0]
        if jreg.ndim != 2 or jreg.shape[1] != nv or jreg.shape[0] < NUM_JOINTS:
            raise fail("J_regressor", f"expected shape (J >= {NUM_JOINTS}, V = {nv}), got {jreg.shape}")
        if sd.ndim != 3 or sd.shape[:2] != (nv, 3):
            raise fail("shapedirs", f"expected shape ({nv}, 3, B), got {sd.shape}")
        for key, arr in arrays.items():
            if not np.all(np.isfinite(arr)):
                raise fail(key, "contains NaN or Inf")
        if "kintree_table" in arrays:
            kt = arrays["kintree_table"]
            if kt.ndim != 2 or kt.shape[0] != 2 or kt.shape[1] < NUM_JOINTS:
                raise fail("kintree_table", f"expected shape (2, J >= {NUM_JOINTS}), got {kt.shape}")
            par = kt[0, :NUM_JOINTS].astype(np.int64)
            par[0] = -1  # the root's parent is stored as -1 or as 2**32 - 1
            if not np.array_equal(par, SMPL_PARENTS):
                raise fail("kintree_table", f"parents {par.tolist()} differ from the SMPL tree {list(SMPL_PARENTS)}")
        b = np.zeros(0) if betas is None else np.asarray(betas, dtype=np.float64).ravel()
        nb = min(b.size, sd.shape[2])
        if np.any(b[nb:] != 0.0):
            raise fail("shapedirs", f"has {sd.shape[2]} shape directions but betas has {b.size} non-zero coefficients")
        verts = vt.astype(np.float64) + sd[:, :, :nb].astype(np.float64) @ b[:nb]
        joints = jreg[:NUM_JOINTS].astype(np.float64) @ verts
        return cls.from_joints(joints)


def rest_joint_positions(skeleton: Skeleton) -> np.ndarray:
    """Rest (T-pose) joint positions (22, 3) m in the SMPL frame, relative to the body origin."""
    pos = np.zeros((NUM_JOINTS, 3))
    for i in range(NUM_JOINTS):
        p = skeleton.parents[i]
        pos[i] = skeleton.offsets[i] + (pos[p] if p >= 0 else 0.0)
    return pos


def rest_pose_positions(skeleton: Skeleton) -> np.ndarray:
    """Rest joint positions (22, 3) m in the robot-like frame (z up, x forward, y left), pelvis at 0."""
    pos = rest_joint_positions(skeleton)
    return (pos - pos[0]) @ SMPL_TO_ROBOT.T


def forward_kinematics(
    skeleton: Skeleton, root_orient: np.ndarray, body_pose: np.ndarray, trans: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions and orientations of the 22 body joints, AMASS semantics.

    Computed by a Warp CPU kernel (:func:`warploco.kernels.smpl_fk.skeleton_fk`: quaternion products,
    one thread per frame, the GIL released); equal to the NumPy reference
    :func:`_forward_kinematics_numpy` to float64 round-off.

    Args:
        skeleton: the rest skeleton (SMPL frame offsets).
        root_orient: (T, 3) axis-angle [rad], pelvis orientation (world from SMPL frame).
        body_pose: (T, 21, 3) axis-angle [rad], local rotations of joints 1..21 in their parent's frame.
        trans: (T, 3) m, body-model translation (world, z up).

    Returns:
        joint_pos: (T, 22, 3) float64 world positions [m]; ``joint_pos[:, 0] = trans + J0``.
        joint_rot: (T, 22, 4) float64 world orientations, (w, x, y, z): the rotation from the
            SMPL rest frame of each joint to the world (identity local rotations everywhere and
            ``root_orient = 0`` give identity, i.e. a y-up T-pose).
    """
    root_orient = np.asarray(root_orient, dtype=np.float64)
    body_pose = np.asarray(body_pose, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    t = root_orient.shape[0]
    if root_orient.shape != (t, 3) or body_pose.shape != (t, NUM_JOINTS - 1, 3) or trans.shape != (t, 3):
        raise ValueError(
            f"forward_kinematics: expected root_orient (T, 3), body_pose (T, 21, 3), trans (T, 3); "
            f"got {root_orient.shape}, {body_pose.shape}, {trans.shape}"
        )
    from warploco.kernels import smpl_fk

    aa = np.concatenate([root_orient[:, None], body_pose], axis=1)  # (T, 22, 3)
    return smpl_fk.skeleton_fk(skeleton.parents, skeleton.offsets, aa, trans + skeleton.offsets[0])


def _forward_kinematics_numpy(
    skeleton: Skeleton, root_orient: np.ndarray, body_pose: np.ndarray, trans: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """NumPy reference of :func:`forward_kinematics` (rotation matrices; the code before the Warp kernel)."""
    local = rot.axis_angle_to_matrix(np.concatenate([root_orient[:, None], body_pose], axis=1))  # (T, 22, 3, 3)
    pos, world_r = fk_local_matrices(skeleton, local, trans + skeleton.offsets[0])
    return pos, rot.matrix_to_quat(world_r)


def fk_local_matrices(
    skeleton: Skeleton, local_rot: np.ndarray, pelvis_pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics from local rotation matrices.

    Args:
        skeleton: the rest skeleton.
        local_rot: (T, 22, 3, 3); ``local_rot[:, 0]`` is the pelvis world orientation, the others
            are local rotations in the parent's frame.
        pelvis_pos: (T, 3) pelvis world position [m] (``trans + J0`` in AMASS terms).

    Returns: joint positions (T, 22, 3) [m] and world rotation matrices (T, 22, 3, 3).
    """
    t = local_rot.shape[0]
    world_r = np.empty((t, NUM_JOINTS, 3, 3))
    pos = np.empty((t, NUM_JOINTS, 3))
    world_r[:, 0] = local_rot[:, 0]
    pos[:, 0] = pelvis_pos
    for i in range(1, NUM_JOINTS):
        p = skeleton.parents[i]
        world_r[:, i] = world_r[:, p] @ local_rot[:, i]
        pos[:, i] = pos[:, p] + world_r[:, p] @ skeleton.offsets[i]
    return pos, world_r


@dataclass
class HumanMotion:
    """Human joint trajectories: the retargeter's input.

    Attributes:
        name: clip name (relative path without extension).
        source: file the clip came from.
        fps: frame rate [Hz].
        joint_pos: (T, 22, 3) float64, world joint positions [m], z up (order `SMPL_JOINT_NAMES`).
        joint_rot: (T, 22, 4) float64, world joint orientations (w, x, y, z), SMPL rest frame -> world.
        betas: (B,) shape coefficients of the clip.
        gender: "male" | "female" | "neutral" (as stored in the clip).
    """

    name: str
    source: str
    fps: float
    joint_pos: np.ndarray
    joint_rot: np.ndarray
    betas: np.ndarray
    gender: str

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.joint_pos.shape[0])


def motion_from_clip(clip, skeleton: Skeleton | None = None) -> HumanMotion:
    """Joint trajectories of an `AmassClip` (at the clip's fps) by `forward_kinematics`.

    Args:
        clip: a `warploco.imitation.amass.AmassClip`.
        skeleton: rest skeleton (default: the neutral one, whatever the clip's betas/gender; pass
            `Skeleton.from_body_model(path, clip.betas)` for the exact one).
    """
    skeleton = skeleton or Skeleton.neutral()
    pos, quat = forward_kinematics(skeleton, clip.root_orient, clip.body_pose, clip.trans)
    return HumanMotion(
        name=clip.name,
        source=clip.source,
        fps=float(clip.fps),
        joint_pos=pos,
        joint_rot=quat,
        betas=np.asarray(clip.betas, dtype=np.float64).copy(),
        gender=clip.gender,
    )

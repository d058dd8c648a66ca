"""BVH motion capture -> :class:`~warploco.imitation.smpl.HumanMotion` (the retargeter's 22 SMPL joints).

Three parts:

1. **Parser** (:func:`parse_bvh`): the hierarchy (``ROOT`` / ``JOINT`` / ``End Site``, ``OFFSET``,
   ``CHANNELS`` in any order and number per joint), ``Frames`` and ``Frame Time``, and the motion
   lines. Rotation channels compose in the order listed (``Zrotation Yrotation Xrotation`` is
   ``Rz Ry Rx``, degrees); position channels replace the joint's OFFSET on their axes (the root's
   6 channels give its absolute position). :func:`forward_kinematics` gives world positions and
   rotations in the file's own frame and units.
2. **Rigs** (:class:`Rig`): which BVH joint is each of the 22 SMPL joints, the file's units
   [m per unit] and up axis. Built in: :data:`CMU_CGSPEED`, :data:`CMU_3DSMAX` (both CMU 31-joint
   namings, 0.05644 m per unit, Y up, 120 fps) and :data:`LAFAN1` (22 joints, cm, Y up, 30 fps);
   any other rig from a small JSON / TOML file (:func:`load_rig`). :func:`detect_rig` picks a
   built-in rig by joint names.
3. **Joint frames independent of the rig's rest pose** (:func:`to_human_motion`). BVH local
   rotations are relative to the rig's zero pose, which differs between rigs (CMU's T-pose with
   splayed legs, 3dsMax's arms down, LAFAN1's every bone along +x), so the rig's rotations are not
   used for the limbs at all. The retargeter needs, per SMPL joint, the rotation taking the SMPL
   rest bone to the current bone (``HumanMotion.joint_rot``); it is rebuilt from positions:

   - the **pelvis** and the **thorax** (``spine3``, which orients the shoulders) are rigid bodies:
     their world rotation is the rig joint's world rotation times a constant calibration ``C``
     that maps the SMPL rest frame (lateral = left - right hip / shoulder, up = toward the neck)
     onto the same two directions in the rig's zero pose, expressed in that joint's own frame
     (valid even when the zero pose is not a stance, since these offsets are rigid in the joint);
   - every **limb and chain joint** gets the minimal rotation (swing) that takes its SMPL rest bone,
     carried by its parent's frame, onto the current bone (joint -> child positions): the twist
     about the bone follows the parent, which is the one convention every rig can share.

   Two rigs that write the same motion (same joint positions) therefore give the same
   ``HumanMotion`` whatever their rest poses, bone axes and channel orders (``tests/test_bvh.py``).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warploco import rotations as rot
from warploco.imitation import smpl

log = logging.getLogger(__name__)

CMU_UNIT = (1.0 / 0.45) * 2.54 / 100.0
"""Metres per CMU BVH unit (the files are in inches / 0.45): 0.05644 m."""

_AXES = {"X": 0, "Y": 1, "Z": 2}


class BvhError(ValueError):
    """A BVH file cannot be used; the message names the file and the line or joint.

    Attributes: ``path``, ``line`` (1-based, or None), ``joint`` (or None).
    """

    def __init__(self, path: str | Path, problem: str, *, line: int | None = None, joint: str | None = None) -> None:
        self.path, self.line, self.joint = str(path), line, joint
        where = f"{path}" + (f":{line}" if line is not None else "") + (f": joint '{joint}'" if joint else "")
        super().__init__(f"{where}: {problem}")


@dataclass
class Bvh:
    """A parsed BVH file (file units and frame).

    Attributes:
        path: source file.
        names: (J,) joint names, parents before children (file order).
        parents: (J,) int64 parent index (-1 for the root).
        offsets: (J, 3) float64 OFFSET of each joint from its parent [file units].
        channels: per joint, its channel names (e.g. ``("Zrotation", "Yrotation", "Xrotation")``).
        end_sites: joint index -> End Site OFFSET (3,) [file units].
        frame_time: seconds per frame (> 0).
        motion: (F, C) float64 channel values (positions in file units, rotations in degrees).
    """

    path: str
    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)
    frame_time: float = 1.0 / 120.0
    motion: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def channel_index(self) -> list[int]:
        """First motion column of each joint's channels. Shape: (J,)."""
        return list(np.cumsum([0] + [len(c) for c in self.channels[:-1]]))

    def to_text(self, digits: int = 6) -> str:
        """The file as BVH text (tabs, ``digits`` decimals), e.g. to write test clips."""
        out = ["HIERARCHY"]
        children = {i: [j for j in range(len(self.names)) if self.parents[j] == i] for i in range(len(self.names))}

        def emit(j: int, depth: int) -> None:
            pad = "\t" * depth
            out.append(f"{pad}{'ROOT' if self.parents[j] < 0 else 'JOINT'} {self.names[j]}")
            out.append(pad + "{")
            out.append(pad + "\tOFFSET " + " ".join(f"{v:.{digits}f}" for v in self.offsets[j]))
            out.append(pad + f"\tCHANNELS {len(self.channels[j])} " + " ".join(self.channels[j]))
            for c in children[j]:
                emit(c, depth + 1)
            if j in self.end_sites:
                out.extend([pad + "\tEnd Site", pad + "\t{"])
                out.append(pad + "\t\tOFFSET " + " ".join(f"{v:.{digits}f}" for v in self.end_sites[j]))
                out.append(pad + "\t}")
            out.append(pad + "}")

        emit(0, 0)
        out += ["MOTION", f"Frames: {self.num_frames}", f"Frame Time: {self.frame_time:.8f}"]
        out += [" ".join(f"{v:.{digits}f}" for v in row) for row in self.motion]
        return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------------
# Parser


def parse_bvh(path: str | Path, text: str | None = None) -> Bvh:
    """Read a BVH file (or ``text``, named ``path`` in errors).

    Raises:
        BvhError: unreadable file, bad hierarchy (unknown keyword, unbalanced braces, a bad
            OFFSET / CHANNELS line, duplicate joint), missing MOTION / Frames / Frame Time, a frame
            time <= 0, a motion line whose value count differs from the channel count, fewer motion
            lines than ``Frames`` (truncated), a non-number, NaN / Inf (line and joint named).
    """
    path = Path(path)
    if text is None:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            raise BvhError(path, f"cannot read ({type(exc).__name__}: {exc})") from exc
    lines = text.splitlines()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[int | str] = []  # joint index, or "end" for an End Site
    pending: int | str | None = None  # declared, its "{" not seen yet
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines) or lines[i].strip().upper() != "HIERARCHY":
        raise BvhError(path, "expected 'HIERARCHY' as the first line", line=i + 1)
    i += 1
    while True:
        if i >= len(lines):
            raise BvhError(path, "file ends inside the hierarchy (truncated); expected 'MOTION'", line=i)
        tok = lines[i].split()
        ln = i + 1
        i += 1
        if not tok:
            continue
        key = tok[0].upper()
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not names and not stack) or pending is not None or len(tok) < 2:
                raise BvhError(path, f"unexpected '{' '.join(tok)}' (one ROOT first, then JOINTs inside it)", line=ln)
            name = " ".join(tok[1:])
            if name in names:
                raise BvhError(path, "duplicate joint name", line=ln, joint=name)
            if stack and stack[-1] == "end":
                raise BvhError(path, "a JOINT inside an End Site", line=ln, joint=name)
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(np.zeros(3))
            channels.append(())
            pending = len(names) - 1
        elif key == "END":
            if not stack or stack[-1] == "end" or pending is not None:
                raise BvhError(path, "'End Site' outside a joint", line=ln)
            pending = "end"
        elif key == "{":
            if pending is None:
                raise BvhError(path, "'{' without a ROOT / JOINT / End Site before it", line=ln)
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                raise BvhError(path, "unbalanced '}'", line=ln)
            stack.pop()
        elif key == "OFFSET":
            if not stack:
                raise BvhError(path, "OFFSET outside a joint", line=ln)
            vals = _floats(path, ln, tok[1:], 3, "OFFSET")
            if stack[-1] == "end":
                end_sites[int(stack[-2])] = vals
            else:
                offsets[int(stack[-1])] = vals
        elif key == "CHANNELS":
            if not stack or stack[-1] == "end":
                raise BvhError(path, "CHANNELS outside a joint", line=ln)
            j = int(stack[-1])
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                raise BvhError(path, "CHANNELS needs a count", line=ln, joint=names[j]) from None
            chans = tuple(tok[2:])
            bad = [c for c in chans if len(c) != 9 or c[0].upper() not in _AXES or c[1:].lower() not in _CH_KINDS]
            if n != len(chans) or bad:
                raise BvhError(
                    path, f"CHANNELS {n} lists {len(chans)} names {chans} (bad: {bad})", line=ln, joint=names[j]
                )
            channels[j] = tuple(c[0].upper() + c[1:].lower() for c in chans)
        elif key == "MOTION":
            if stack or pending is not None or not names:
                raise BvhError(path, "MOTION before the hierarchy is closed (unbalanced braces)", line=ln)
            break
        else:
            raise BvhError(path, f"unknown hierarchy keyword {tok[0]!r}", line=ln)
    frames_ln, frames = _header(path, lines, i, "Frames:")
    ft_ln, frame_time = _header(path, lines, i + 1, "Frame Time:")
    nf = int(frames)
    if frames != nf or nf < 1:
        raise BvhError(path, f"Frames must be a positive integer, got {frames}", line=frames_ln)
    if not (math.isfinite(frame_time) and frame_time > 0.0):
        raise BvhError(path, f"Frame Time must be > 0 seconds, got {frame_time}", line=ft_ln)
    nc = sum(len(c) for c in channels)
    body = [(k + 1, ln) for k, ln in enumerate(lines[i + 2 :], start=i + 2) if ln.strip()]
    if len(body) < nf:
        raise BvhError(path, f"truncated: Frames says {nf} but only {len(body)} motion lines follow", line=len(lines))
    if len(body) > nf:
        log.warning("%s: %d motion lines after the %d frames declared are ignored", path, len(body) - nf, nf)
    motion = np.empty((nf, nc))
    for f, (ln, line) in enumerate(body[:nf]):
        tok = line.split()
        if len(tok) != nc:
            raise BvhError(path, f"motion line has {len(tok)} values; the hierarchy has {nc} channels", line=ln)
        motion[f] = _floats(path, ln, tok, nc, "motion")
    bvh = Bvh(
        path=str(path), names=tuple(names), parents=np.array(parents, dtype=np.int64),
        offsets=np.array(offsets), channels=tuple(channels), end_sites=end_sites,
        frame_time=float(frame_time), motion=motion,
    )  # fmt: skip
    if not np.all(np.isfinite(motion)) or not np.all(np.isfinite(bvh.offsets)):
        if not np.all(np.isfinite(bvh.offsets)):
            raise BvhError(
                path, "OFFSET contains NaN or Inf", joint=names[int(np.argwhere(~np.isfinite(bvh.offsets))[0, 0])]
            )
        f, c = (int(v) for v in np.argwhere(~np.isfinite(motion))[0])
        j = int(np.searchsorted(np.cumsum([len(ch) for ch in channels]), c, side="right"))
        raise BvhError(path, f"NaN or Inf in channel {c} ({channels[j][c - bvh.channel_index()[j]]})",
                       line=body[f][0], joint=names[j])  # fmt: skip
    return bvh


_CH_KINDS = ("position", "rotation")


def _floats(path: Path, ln: int, tok: list[str], n: int, what: str) -> np.ndarray:
    if len(tok) != n:
        raise BvhError(path, f"{what}: expected {n} numbers, got {len(tok)}", line=ln)
    try:
        return np.array([float(t) for t in tok])
    except ValueError:
        raise BvhError(path, f"{what}: not a number in {' '.join(tok)[:80]!r}", line=ln) from None


def _header(path: Path, lines: list[str], i: int, label: str) -> tuple[int, float]:
    if i >= len(lines) or not lines[i].strip().lower().startswith(label.lower()):
        raise BvhError(path, f"expected '{label} <number>' after MOTION (truncated?)", line=min(i + 1, len(lines)))
    try:
        return i + 1, float(lines[i].split(":", 1)[1])
    except ValueError:
        raise BvhError(path, f"'{label}' needs a number", line=i + 1) from None


# --------------------------------------------------------------------------------------------
# Forward kinematics


def local_transforms(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame local rotations (F, J, 3, 3) and translations (F, J, 3) [file units] of every joint:
    rotation channels composed in the listed order, position channels replacing the OFFSET's axes."""
    nf, nj = bvh.num_frames, len(bvh.names)
    rmat = np.broadcast_to(np.eye(3), (nf, nj, 3, 3)).copy()
    trans = np.broadcast_to(bvh.offsets, (nf, nj, 3)).copy()
    fns = {"X": rot.rot_x, "Y": rot.rot_y, "Z": rot.rot_z}
    for j, (start, chans) in enumerate(zip(bvh.channel_index(), bvh.channels, strict=True)):
        for k, c in enumerate(chans):
            col = bvh.motion[:, start + k]
            if c.endswith("position"):
                trans[:, j, _AXES[c[0]]] = col
            else:
                rmat[:, j] = rmat[:, j] @ fns[c[0]](np.deg2rad(col))
    return rmat, trans


def forward_kinematics(bvh: Bvh, rmat: np.ndarray | None = None, trans: np.ndarray | None = None):
    """World joint positions (F, J, 3) [file units] and rotations (F, J, 3, 3) in the file's frame,
    from :func:`local_transforms` (or the given local rotations / translations)."""
    if rmat is None or trans is None:
        rmat, trans = local_transforms(bvh)
    pos = np.empty(trans.shape)
    world = np.empty(rmat.shape)
    for j, p in enumerate(bvh.parents):
        if p < 0:
            pos[:, j], world[:, j] = trans[:, j], rmat[:, j]
        else:
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", world[:, p], trans[:, j])
            world[:, j] = world[:, p] @ rmat[:, j]
    return pos, world


# --------------------------------------------------------------------------------------------
# Rigs


@dataclass(kw_only=True)
class Rig:
    """How a BVH skeleton maps onto the 22 SMPL joints."""

    name: str
    """Rig name, recorded per clip in the retargeting report."""
    joints: dict[str, str]
    """SMPL joint name (:data:`~warploco.imitation.smpl.SMPL_JOINT_NAMES`) -> BVH joint name; all 22."""
    unit: float
    """Metres per BVH position unit."""
    up: str = "y"
    """The file's up axis: ``"y"`` or ``"z"``."""

    def __post_init__(self) -> None:
        missing = [j for j in smpl.SMPL_JOINT_NAMES if j not in self.joints]
        unknown = sorted(set(self.joints) - set(smpl.SMPL_JOINT_NAMES))
        if missing or unknown:
            raise ValueError(
                f"rig {self.name!r}: joints must map all 22 SMPL joints; missing {missing}, unknown {unknown}"
            )
        if not (isinstance(self.unit, int | float) and math.isfinite(self.unit) and self.unit > 0):
            raise ValueError(f"rig {self.name!r}: unit must be > 0 metres per BVH unit, got {self.unit!r}")
        if self.up not in ("y", "z"):
            raise ValueError(f"rig {self.name!r}: up must be 'y' or 'z', got {self.up!r}")


def _rig(name: str, unit: float, names: str) -> Rig:
    return Rig(name=name, unit=unit, joints=dict(zip(smpl.SMPL_JOINT_NAMES, names.split(), strict=True)))


# In SMPL order: pelvis l_hip r_hip spine1 l_knee r_knee spine2 l_ankle r_ankle spine3 l_foot r_foot neck
# l_collar r_collar head l_shoulder r_shoulder l_elbow r_elbow l_wrist r_wrist.
CMU_CGSPEED = _rig(
    "cmu_cgspeed", CMU_UNIT,
    "Hips LeftUpLeg RightUpLeg LowerBack LeftLeg RightLeg Spine LeftFoot RightFoot Spine1 LeftToeBase RightToeBase "
    "Neck1 LeftShoulder RightShoulder Head LeftArm RightArm LeftForeArm RightForeArm LeftHand RightHand",
)  # fmt: skip
"""CMU 31-joint skeleton, cgspeed names (``LeftUpLeg LeftLeg LeftFoot LeftToeBase ... LowerBack Spine Spine1``)."""
CMU_3DSMAX = _rig(
    "cmu_3dsmax", CMU_UNIT,
    "Hips LeftHip RightHip lowerback LeftKnee RightKnee Chest LeftAnkle RightAnkle Chest2 LeftToe RightToe "
    "Neck LeftCollar RightCollar Head LeftShoulder RightShoulder LeftElbow RightElbow LeftWrist RightWrist",
)  # fmt: skip
"""CMU 31-joint skeleton, 3dsMax-friendly names (``LeftHip LeftKnee LeftAnkle LeftToe lowerback Chest Chest2 ...``)."""
LAFAN1 = _rig(
    "lafan1", 0.01,
    "Hips LeftUpLeg RightUpLeg Spine LeftLeg RightLeg Spine1 LeftFoot RightFoot Spine2 LeftToe RightToe "
    "Neck LeftShoulder RightShoulder Head LeftArm RightArm LeftForeArm RightForeArm LeftHand RightHand",
)  # fmt: skip
"""Ubisoft LAFAN1 22-joint skeleton (cm, Y up, 30 fps, every bone along +x in its zero pose)."""
BUILTIN_RIGS: tuple[Rig, ...] = (CMU_CGSPEED, CMU_3DSMAX, LAFAN1)
"""Rigs :func:`detect_rig` recognises, tried in this order."""


def detect_rig(bvh: Bvh) -> Rig:
    """The first built-in rig whose 22 joint names all occur in the file.

    Raises: BvhError naming the file and the closest rig's missing joints.
    """
    present = set(bvh.names)
    best = None
    for r in BUILTIN_RIGS:
        missing = [n for n in r.joints.values() if n not in present]
        if not missing:
            return r
        if best is None or len(missing) < len(best[1]):
            best = (r, missing)
    raise BvhError(
        bvh.path,
        f"unknown rig: not {', '.join(r.name for r in BUILTIN_RIGS)} (closest, {best[0].name}, lacks "
        f"{best[1][:6]}); pass a rig mapping file (JSON / TOML with unit, up, [joints]) for this skeleton",
    )


def load_rig(path: str | Path) -> Rig:
    """A rig from a JSON or TOML file: ``name`` (default: the file stem), ``unit`` [m per BVH unit],
    ``up`` (``"y"`` | ``"z"``, default ``"y"``) and ``joints``: a table SMPL joint -> BVH joint (all 22).

    Raises: ValueError naming the file and the field.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(raw.decode("utf-8"))
        else:
            data = json.loads(raw)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise ValueError(f"{path}: cannot read the rig mapping ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("joints"), dict):
        raise ValueError(f"{path}: field 'joints': expected a table SMPL joint -> BVH joint name")
    if "unit" not in data:
        raise ValueError(f"{path}: field 'unit': missing; expected metres per BVH unit (0.01 for cm)")
    try:
        return Rig(name=str(data.get("name", path.stem)), joints={str(k): str(v) for k, v in data["joints"].items()},
                   unit=data["unit"], up=str(data.get("up", "y")).lower())  # fmt: skip
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def resolve_rig(rig: Rig | str | Path | None, bvh: Bvh) -> Rig:
    """``rig`` as a :class:`Rig`: None detects it (:func:`detect_rig`), a built-in name, or a mapping file."""
    if rig is None:
        return detect_rig(bvh)
    if isinstance(rig, Rig):
        return rig
    for r in BUILTIN_RIGS:
        if str(rig) == r.name:
            return r
    return load_rig(rig)


# --------------------------------------------------------------------------------------------
# Rig-independent SMPL joint frames


_Y_UP_TO_Z_UP = smpl.SMPL_TO_ROBOT
_CALIBRATED = {  # rigid body -> (lateral from, lateral to, up from, up to): SMPL joints spanning its frame
    "pelvis": ("right_hip", "left_hip", "pelvis", "neck"),
    "spine3": ("right_shoulder", "left_shoulder", "spine3", "head"),
}
_BONE_CHILD = {  # joint -> the child whose direction it swings to (None: keeps its parent's frame)
    "left_hip": "left_knee", "right_hip": "right_knee", "spine1": "spine2", "left_knee": "left_ankle",
    "right_knee": "right_ankle", "spine2": "spine3", "left_ankle": "left_foot", "right_ankle": "right_foot",
    "left_foot": None, "right_foot": None, "neck": "head", "left_collar": "left_shoulder",
    "right_collar": "right_shoulder", "head": None, "left_shoulder": "left_elbow", "right_shoulder": "right_elbow",
    "left_elbow": "left_wrist", "right_elbow": "right_wrist", "left_wrist": None, "right_wrist": None,
}  # fmt: skip


def _frame(lateral: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Orthonormal frame (..., 3, 3), columns (lateral, up', lateral x up'), by Gram-Schmidt."""
    e1 = lateral / np.linalg.norm(lateral, axis=-1, keepdims=True)
    e2 = up - np.sum(up * e1, axis=-1, keepdims=True) * e1
    e2 /= np.linalg.norm(e2, axis=-1, keepdims=True)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def swing(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Minimal rotations (w, x, y, z) taking directions ``a`` onto ``d`` (..., 3) (identity where
    either is zero; a half turn about an axis normal to ``a`` where they are opposite). Shape (..., 4)."""
    na, nd = np.linalg.norm(a, axis=-1, keepdims=True), np.linalg.norm(d, axis=-1, keepdims=True)
    ok = (na[..., 0] > 1e-9) & (nd[..., 0] > 1e-9)
    a, d = a / np.maximum(na, 1e-12), d / np.maximum(nd, 1e-12)
    q = np.concatenate([1.0 + np.sum(a * d, axis=-1, keepdims=True), np.cross(a, d)], axis=-1)
    opposite = q[..., 0] < 1e-9
    if np.any(opposite):
        ax = np.cross(a[opposite], np.array([1.0, 0.0, 0.0]))
        weak = np.linalg.norm(ax, axis=-1) < 1e-6
        ax[weak] = np.cross(a[opposite][weak], np.array([0.0, 1.0, 0.0]))
        q[opposite] = np.concatenate([np.zeros((ax.shape[0], 1)), ax], axis=-1)
    q[~ok] = np.array([1.0, 0.0, 0.0, 0.0])
    return rot.quat_normalize(q)


def joint_frames(pos: np.ndarray, world_rot: np.ndarray, rest_pos: np.ndarray, rig_index: dict[str, int]) -> np.ndarray:
    """SMPL-convention world rotations (w, x, y, z) of the 22 SMPL joints (module docstring, part 3).

    Args:
        pos: (F, 22, 3) SMPL joint positions [m], world z up.
        world_rot: (F, J, 3, 3) rig joint rotations, already in the z-up world (``M W`` with M the
            up-axis change).
        rest_pos: (J, 3) rig zero-pose joint positions (any unit, the file frame).
        rig_index: SMPL joint name -> rig joint index.

    Returns: (F, 22, 4).
    """
    s_rest = smpl.rest_joint_positions(smpl.Skeleton.neutral())
    ji = smpl.JOINT_INDEX
    out = np.zeros(pos.shape[:2] + (4,))
    for j, name in enumerate(smpl.SMPL_JOINT_NAMES):
        if name in _CALIBRATED:
            l0, l1, u0, u1 = _CALIBRATED[name]
            f_rig = _frame(
                rest_pos[rig_index[l1]] - rest_pos[rig_index[l0]], rest_pos[rig_index[u1]] - rest_pos[rig_index[u0]]
            )
            f_smpl = _frame(s_rest[ji[l1]] - s_rest[ji[l0]], s_rest[ji[u1]] - s_rest[ji[u0]])
            out[:, j] = rot.matrix_to_quat(world_rot[:, rig_index[name]] @ (f_rig @ f_smpl.T))
            continue
        parent = out[:, smpl.SMPL_PARENTS[j]]
        child = _BONE_CHILD[name]
        if child is None:
            out[:, j] = parent
            continue
        bone = rot.quat_rotate(parent, np.broadcast_to(smpl.NEUTRAL_OFFSETS[ji[child]], parent.shape[:-1] + (3,)))
        out[:, j] = rot.quat_normalize(rot.quat_mul(swing(bone, pos[:, ji[child]] - pos[:, j]), parent))
    return rot.quat_continuous(out)


def _resample_local(rmat: np.ndarray, trans: np.ndarray, src_fps: float, fps: float):
    from warploco.imitation import amass

    if src_fps == fps:
        return rmat, trans
    idx = amass.resample_times(rmat.shape[0], src_fps, fps)
    q = rot.quat_continuous(rot.matrix_to_quat(rmat), axis=0)
    i0 = np.clip(np.floor(idx).astype(np.int64), 0, max(q.shape[0] - 2, 0))
    i1 = np.minimum(i0 + 1, q.shape[0] - 1)
    frac = np.broadcast_to((idx - i0)[:, None], q[i0].shape[:-1])
    return rot.quat_to_matrix(rot.slerp(q[i0], q[i1], frac)), amass.resample_linear(trans, idx)


@dataclass
class BvhMotion:
    """A BVH clip as the retargeter's input."""

    motion: smpl.HumanMotion
    """22 SMPL joints, z up, metres, at the requested fps."""
    skeleton: smpl.Skeleton
    """SMPL-shaped skeleton with the rig's bone lengths (SMPL rest directions): fits the scale."""
    rig: str
    """Rig name."""


def load_motion(
    path: str | Path, *, fps: float = 50.0, rig: Rig | str | Path | None = None, root: str | Path | None = None
) -> BvhMotion:
    """Read a BVH file and turn it into SMPL joint trajectories at ``fps`` [Hz].

    Args:
        path: the ``.bvh`` file.
        fps: output frame rate (rotations slerped, positions linear, then forward kinematics).
        rig: None (detect a built-in rig from the joint names), a built-in rig name, a rig
            mapping file (:func:`load_rig`) or a :class:`Rig`.
        root: folder that names the clip (its path relative to ``root`` without extension).

    Raises:
        BvhError: a bad file (:func:`parse_bvh`), an unknown rig, a mapped joint missing from the
            file, or a clip shorter than 2 frames at ``fps``.
        ValueError: ``fps`` <= 0 or a bad rig mapping file.
    """
    from warploco.imitation import amass

    if not fps > 0:
        raise ValueError(f"load_motion: fps must be > 0, got {fps}")
    bvh = parse_bvh(path)
    r = resolve_rig(rig, bvh)
    absent = [f"{s} -> {b}" for s, b in r.joints.items() if b not in bvh.names]
    if absent:
        raise BvhError(path, f"rig {r.name!r} maps joints the file lacks: {absent}")
    rmat, trans = local_transforms(bvh)
    if bvh.num_frames < 2 or amass.resample_times(bvh.num_frames, bvh.fps, fps).size < 2:
        raise BvhError(
            path, f"clip of {bvh.num_frames} frame(s) at {bvh.fps:.3f} fps gives fewer than 2 frames at {fps} Hz"
        )
    rmat, trans = _resample_local(rmat, trans, bvh.fps, fps)
    pos, world = forward_kinematics(bvh, rmat, trans)
    m = _Y_UP_TO_Z_UP if r.up == "y" else np.eye(3)
    index = {s: bvh.names.index(b) for s, b in r.joints.items()}
    sel = [index[n] for n in smpl.SMPL_JOINT_NAMES]
    joint_pos = r.unit * pos[:, sel] @ m.T
    zero = np.zeros_like(bvh.motion[:1])
    rest = forward_kinematics(Bvh(path=bvh.path, names=bvh.names, parents=bvh.parents, offsets=bvh.offsets,
                                  channels=bvh.channels, motion=zero))[0][0]  # fmt: skip
    joint_rot = joint_frames(joint_pos, m @ world, rest, index)
    lengths = np.linalg.norm(joint_pos[:, 1:] - joint_pos[:, list(smpl.SMPL_PARENTS[1:])], axis=-1)
    unit_dirs = smpl.NEUTRAL_OFFSETS / np.linalg.norm(smpl.NEUTRAL_OFFSETS, axis=-1, keepdims=True)
    offsets = smpl.NEUTRAL_OFFSETS.copy()
    offsets[1:] = np.median(lengths, axis=0)[:, None] * unit_dirs[1:]
    motion = smpl.HumanMotion(
        name=amass.clip_name(path, root), source=str(path), fps=float(fps), joint_pos=joint_pos,
        joint_rot=joint_rot, betas=np.zeros(0), gender="neutral",
    )  # fmt: skip
    return BvhMotion(motion=motion, skeleton=smpl.Skeleton(offsets=offsets), rig=r.name)

"""How human-like a gait is: stride measures, arm swing, joint-angle distributions and the motion prior.

The paper uses demonstrations so that the H1 walks like a human. This module measures it, the same way
for a robot rollout (:mod:`warploco.export.rollout`) and for the retargeted human clips of a motion
library (:mod:`warploco.imitation.motion_lib`), at matched speeds.

**Input.** A :class:`GaitSeries` is one contiguous sequence at ``fps``: pelvis position and orientation,
the 19 joint angles, the world positions of the foot sites (``left_foot``, ``right_foot``, both
sources use the same sites) and optionally foot contact flags (C MuJoCo's foot-floor contacts of a
rollout) and the pelvis-relative end effectors (for the prior's features). Without contact flags,
:func:`kinematic_contacts` decides: a foot is down when its site is within ``height_tol`` of its
stance height (the 5th percentile of its height over the series) and moves horizontally slower than
``speed_tol``; runs shorter than ``min_frames`` are merged into their neighbours. The rule counts the
slow first and last centimetres of a swing as contact: on scripted gaits it reads the double support
0.04-0.07 high (tests/test_gait.py), and a retargeted stance foot that rolls or skates reads as
lifted; use the same rule for every row that is compared (``series_from_rollout(contacts=...)``).

**Strides.** A stride of a foot runs from one touchdown (first contact frame after a swing) to its
next touchdown. Per stride (:func:`strides`):

==================  ==========================================================================
``speed``           pelvis displacement over the stride / its duration, along the mean heading [m/s]
``lateral``         ... across the heading [m/s]
``step_freq``       2 / stride duration [Hz] (two steps per stride)
``stride_len``      horizontal distance between the foot's two touchdown positions [m]
``clearance``       max height of the swinging foot above its stance height in the stride [m]
``double_support``  fraction of the stride's frames with both feet down [-]
``arm_amp``         arm-swing amplitude: the shoulder-pitch component at the stride frequency,
                    mean of both arms [rad]
``arm_phase``       phase of each shoulder pitch relative to the *opposite* hip pitch at the stride
                    frequency (circular mean of both sides) [deg]; 0 = the left arm swings with the
                    right leg (human walking), 180 = with the same-side leg; NaN when an arm's
                    amplitude is below :data:`MIN_ARM_AMP` (a stiff arm has no phase)
==================  ==========================================================================

The stride-frequency components are one-period Fourier coefficients over the stride's frames
(``sum x exp(-2 pi i t / D)``, mean removed): exact for sinusoids, no filter edge effects.

**Per speed bin** (:func:`bin_measures`): strides whose ``speed`` falls in ``[lo, hi)`` and whose
``|lateral| <= 0.5 speed`` (forward walking) are pooled; the table gives their count and the mean of each
measure, the circular mean of ``arm_phase``, the mean over joints of the 1-D Wasserstein distance
(:func:`wasserstein_1d`) between this row's joint angles (frames of the bin's strides) and the
reference's (the human clips' frames of the same bin) [rad], and the mean motion prior ``phi``
(:func:`prior_phi`, the env's formula on the host) of the bin's frames. The reference set's own
spread (:func:`leave_one_out_w1`: each clip against the other clips) is the floor of ``joint_w1``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from warploco.imitation.motion_lib import heading
from warploco.robot import JOINT_NAMES, NUM_JOINTS

MIN_ARM_AMP = 0.03
"""Arm-swing amplitude [rad] below which an arm has no phase (NaN): about 1.7 degrees."""
MIN_STRIDE_S = 0.16
MAX_STRIDE_S = 3.0
"""Strides shorter / longer than these [s] are not strides (foot shuffles, standing with a foot up)."""
DEFAULT_SPEED_BINS = (0.3, 0.7, 1.2, 1.7)
"""Edges of the forward-speed bins [m/s]: about 0.5, 1.0 and 1.4 m/s (the human clips' speeds)."""
MEASURES = ("speed", "step_freq", "stride_len", "clearance", "double_support", "arm_amp", "arm_phase")
"""Per-stride measures (module docstring)."""
_J = {n: i for i, n in enumerate(JOINT_NAMES)}
SHOULDER_PITCH = (_J["left_shoulder_pitch"], _J["right_shoulder_pitch"])
HIP_PITCH = (_J["left_hip_pitch"], _J["right_hip_pitch"])


class GaitError(ValueError):
    """Input that does not have the layout this module expects (names the source and field)."""


@dataclass(frozen=True, kw_only=True)
class GaitSeries:
    """One contiguous sequence (T frames) of a gait."""

    label: str
    """Where it came from (``rollout.npz env 2 episode 0``, a clip name): error messages and tables."""
    fps: float
    root_pos: np.ndarray
    """(T, 3) pelvis position [m], world, z up."""
    root_quat: np.ndarray
    """(T, 4) pelvis orientation (w, x, y, z)."""
    q: np.ndarray
    """(T, 19) joint angles [rad], :data:`warploco.robot.JOINT_NAMES` order."""
    foot_pos: np.ndarray
    """(T, 2, 3) left / right foot site positions [m], world."""
    contact: np.ndarray | None = None
    """(T, 2) bool foot contact flags, or None (:func:`kinematic_contacts`)."""
    ee_pos_h: np.ndarray | None = None
    """(T, 4, 3) hands and feet, pelvis-relative, heading frame [m] (prior features), or None."""

    def __post_init__(self) -> None:
        t = self.q.shape[0] if np.ndim(self.q) == 2 else -1
        shapes = {"root_pos": (t, 3), "root_quat": (t, 4), "q": (t, NUM_JOINTS), "foot_pos": (t, 2, 3)}
        if self.contact is not None:
            shapes["contact"] = (t, 2)
        if self.ee_pos_h is not None:
            shapes["ee_pos_h"] = (t, 4, 3)
        for key, shape in shapes.items():
            a = np.asarray(getattr(self, key))
            if a.shape != shape:
                raise GaitError(f"{self.label}: field {key!r}: expected shape {shape} (T from q), got {a.shape}")
            if a.dtype != bool and not np.isfinite(a).all():
                raise GaitError(f"{self.label}: field {key!r}: contains NaN or Inf")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise GaitError(f"{self.label}: field 'fps': expected a frame rate > 0 Hz, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return int(self.q.shape[0])


# ------------------------------------------------------------------------------------------------
# Contacts and strides


def _runs(x: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs of equal values of a 1-D bool array: (start, stop, value)."""
    if len(x) == 0:
        return []
    cut = np.flatnonzero(x[1:] != x[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [len(x)]])
    return [(int(a), int(b), bool(x[a])) for a, b in zip(starts, stops, strict=True)]


def debounce(flags: np.ndarray, min_frames: int) -> np.ndarray:
    """Flip inner runs shorter than ``min_frames`` of a (T,) bool array to their neighbours' value
    (shortest first, repeated until none is left; the first and last runs are kept)."""
    x = np.asarray(flags, bool).copy()
    while True:
        runs = _runs(x)
        inner = [r for r in runs[1:-1] if r[1] - r[0] < min_frames]
        if not inner:
            return x
        a, b, v = min(inner, key=lambda r: r[1] - r[0])
        x[a:b] = not v


def kinematic_contacts(
    foot_pos: np.ndarray, fps: float, *, height_tol: float = 0.025, speed_tol: float = 0.3, min_frames: int = 3
) -> np.ndarray:
    """Foot contacts from foot-site kinematics (module docstring). (T, 2, 3) -> (T, 2) bool."""
    p = np.asarray(foot_pos, np.float64)
    z = p[..., 2]
    z0 = np.percentile(z, 5, axis=0)
    v = np.linalg.norm(np.gradient(p[..., :2], 1.0 / fps, axis=0), axis=-1) if len(p) > 1 else np.zeros(z.shape)
    down = (z - z0 < height_tol) & (v < speed_tol)
    return np.stack([debounce(down[:, k], min_frames) for k in range(2)], axis=1)


def touchdowns(contact: np.ndarray) -> list[int]:
    """Frames where a (T,) contact flag turns on after being off (the first frame does not count)."""
    c = np.asarray(contact, bool)
    return [int(i) for i in np.flatnonzero(c[1:] & ~c[:-1]) + 1]


def _fundamental(x: np.ndarray) -> complex:
    """One-period Fourier coefficient of ``x`` over its frames (mean removed), scaled so that
    ``abs`` = amplitude of a sinusoid: ``(2 / N) sum (x - mean) exp(-2 pi i n / N)``."""
    n = len(x)
    w = np.exp(-2j * np.pi * np.arange(n) / n)
    return complex(2.0 / n * np.sum((x - x.mean()) * w))


def _circ_mean_deg(angles_deg: Sequence[float]) -> float:
    a = np.asarray([x for x in angles_deg if np.isfinite(x)], np.float64)
    if a.size == 0:
        return math.nan
    return float(np.degrees(np.angle(np.exp(1j * np.radians(a)).mean())))


def arm_swing(q: np.ndarray) -> tuple[float, float]:
    """(amplitude [rad], phase [deg]) of the arm swing over one stride's frames (module docstring).

    Args:
        q: (N, 19) joint angles of one stride (N frames = one period).
    """
    amps, phases = [], []
    for side in (0, 1):
        arm = _fundamental(q[:, SHOULDER_PITCH[side]])
        leg = _fundamental(q[:, HIP_PITCH[1 - side]])
        amps.append(abs(arm))
        if abs(arm) >= MIN_ARM_AMP and abs(leg) > 1e-9:
            phases.append(float(np.degrees(np.angle(arm * np.conj(leg)))))
        else:
            phases.append(math.nan)
    phase = _circ_mean_deg(phases) if all(np.isfinite(phases)) else math.nan
    return float(np.mean(amps)), phase


def strides(series: GaitSeries, contact: np.ndarray | None = None) -> list[dict]:
    """Every stride of both feet in ``series`` (module docstring), in time order of their start.

    Each dict: ``foot`` (0 left, 1 right), ``start``/``stop`` (frames, stop exclusive = next
    touchdown), ``duration`` [s] and the :data:`MEASURES`.
    """
    if contact is None:
        contact = series.contact if series.contact is not None else kinematic_contacts(series.foot_pos, series.fps)
    contact = np.asarray(contact, bool)
    fps = series.fps
    yaw = heading(series.root_quat)
    out = []
    for foot in (0, 1):
        z = series.foot_pos[:, foot, 2]
        down = contact[:, foot]
        stance_h = float(np.median(z[down])) if down.any() else float(np.percentile(z, 5))
        tds = touchdowns(down)
        for a, b in zip(tds[:-1], tds[1:], strict=True):
            dur = (b - a) / fps
            if not MIN_STRIDE_S <= dur <= MAX_STRIDE_S:
                continue
            h = float(np.angle(np.exp(1j * yaw[a:b]).mean()))
            d = series.root_pos[b, :2] - series.root_pos[a, :2]
            fwd = np.array([math.cos(h), math.sin(h)])
            amp, phase = arm_swing(series.q[a:b])
            out.append(
                {
                    "foot": foot,
                    "start": a,
                    "stop": b,
                    "duration": dur,
                    "speed": float(d @ fwd) / dur,
                    "lateral": float(d[0] * -fwd[1] + d[1] * fwd[0]) / dur,
                    "step_freq": 2.0 / dur,
                    "stride_len": float(np.linalg.norm(series.foot_pos[b, foot, :2] - series.foot_pos[a, foot, :2])),
                    "clearance": float(z[a:b].max() - stance_h),
                    "double_support": float(contact[a:b].all(axis=1).mean()),
                    "arm_amp": amp,
                    "arm_phase": phase,
                }
            )
    return sorted(out, key=lambda s: (s["start"], s["foot"]))


# ------------------------------------------------------------------------------------------------
# Distributions and the prior


def wasserstein_1d(a: np.ndarray, b: np.ndarray) -> float:
    """Exact 1-D Wasserstein-1 distance between two empirical distributions (equal weights per sample):
    the integral over u in (0, 1) of ``|F_a^-1(u) - F_b^-1(u)|``. NaN if either is empty."""
    a = np.sort(np.asarray(a, np.float64).ravel())
    b = np.sort(np.asarray(b, np.float64).ravel())
    if a.size == 0 or b.size == 0:
        return math.nan
    u = np.union1d(np.arange(1, a.size) / a.size, np.arange(1, b.size) / b.size)
    u = np.concatenate([[0.0], u, [1.0]])
    mid = 0.5 * (u[:-1] + u[1:])
    qa = a[np.minimum((mid * a.size).astype(np.int64), a.size - 1)]
    qb = b[np.minimum((mid * b.size).astype(np.int64), b.size - 1)]
    return float(np.sum(np.abs(qa - qb) * np.diff(u)))


def joint_distance(q: np.ndarray, q_ref: np.ndarray, joints: Sequence[int] | None = None) -> float:
    """Mean over joints of :func:`wasserstein_1d` between the joint angles of two frame sets [rad].

    Args:
        q, q_ref: (N, 19) and (M, 19) joint angles.
        joints: columns to compare (default: all 19).
    """
    q, q_ref = np.asarray(q, np.float64), np.asarray(q_ref, np.float64)
    if len(q) == 0 or len(q_ref) == 0:
        return math.nan
    cols = range(q.shape[1]) if joints is None else joints
    return float(np.mean([wasserstein_1d(q[:, j], q_ref[:, j]) for j in cols]))


def prior_phi(q: np.ndarray, ee_pos_h: np.ndarray, library: np.ndarray, cfg) -> np.ndarray:
    """The env's motion prior ``phi = exp(-min_j |f - l_j|^2 / sigma)`` on the host
    (:mod:`warploco.kernels.prior`'s features and formula, float64 distances).

    Args:
        q: (N, 19) joint angles; ee_pos_h: (N, 4, 3) end effectors (pelvis-relative, heading frame).
        library: (M, 31) library features (:func:`warploco.kernels.prior.prior_library`).
        cfg: :class:`warploco.config.PriorCfg` (joint_weight, ee_weight, sigma).

    Returns: (N,) float64 in [0, 1].
    """
    from warploco.kernels.prior import library_features

    f = library_features(q, ee_pos_h, cfg.joint_weight, cfg.ee_weight).astype(np.float64)
    lib = np.asarray(library, np.float64)
    best = np.empty(len(f))
    for s in range(0, len(f), 256):
        d = ((f[s : s + 256, None, :] - lib[None]) ** 2).sum(-1)
        best[s : s + 256] = d.min(axis=1)
    return np.exp(-best / cfg.sigma)


# ------------------------------------------------------------------------------------------------
# Sources


def series_from_motion_library(lib, *, clips: Sequence[int] | None = None) -> list[GaitSeries]:
    """One :class:`GaitSeries` per clip of a :class:`~warploco.imitation.motion_lib.MotionLibrary`
    (contacts: :func:`kinematic_contacts`; feet and hands: its ``body_pos`` end-effector sites)."""
    try:
        feet = [lib.body_names.index(n) for n in ("left_foot", "right_foot")]
    except ValueError:
        raise GaitError(f"motion library: field 'body_names' {lib.body_names} lacks left_foot/right_foot") from None
    if tuple(lib.joint_names) != JOINT_NAMES:
        raise GaitError(f"motion library: field 'joint_names': expected the H1 joints {JOINT_NAMES}")
    ee = lib.end_effectors_heading()
    out = []
    for c in range(lib.num_clips) if clips is None else clips:
        s = lib.clip_slice(c)
        out.append(
            GaitSeries(
                label=lib.clip_names[c],
                fps=lib.fps,
                root_pos=lib.root_pos[s],
                root_quat=lib.root_quat[s],
                q=lib.q[s],
                foot_pos=lib.body_pos[s][:, feet],
                ee_pos_h=ee[s] if len(lib.body_names) == 4 else None,
            )
        )
    return out


def _sites_and_contacts(model, qpos: np.ndarray, contact_max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """C MuJoCo site positions (T, 4, 3) (hands, feet) and foot-floor contacts (T, 2) of qpos rows."""
    import mujoco

    from warploco import robot as robot_mod
    from warploco.kernels.contacts import foot_geom_map
    from warploco.rl.engine_mujoco import foot_floor_contact

    sites = [model.site(s).id for s in (*robot_mod.HAND_SITES, *robot_mod.FOOT_SITES)]
    floor = model.geom(robot_mod.FLOOR_GEOM).id
    geom_foot = foot_geom_map(model, robot_mod.FOOT_BODIES)
    d = mujoco.MjData(model)
    pos = np.empty((len(qpos), 4, 3))
    contact = np.zeros((len(qpos), 2), bool)
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_fwdPosition(model, d)
        pos[i] = d.site_xpos[sites]
        foot_floor_contact(d, floor, geom_foot, contact_max_dist, contact[i])
    return pos, contact


def series_from_rollout(
    rollout, *, contacts: str = "kinematic", contact_max_dist: float = 0.005, model=None, min_frames: int = 10
) -> list[GaitSeries]:
    """One :class:`GaitSeries` per recorded episode of a :class:`~warploco.export.rollout.Rollout`
    (split at ``done``; episodes shorter than ``min_frames`` are skipped).

    Sites (hands, feet) come from C MuJoCo kinematics of the stored ``qpos`` (the same sites as the
    motion library's ``body_pos``). ``contacts``: ``kinematic`` (:func:`kinematic_contacts`, the
    rule used for the human clips) or ``mujoco`` (C MuJoCo's foot-floor contacts closer than
    ``contact_max_dist`` [m], collision detection of the stored positions).
    """
    from warploco.export.rollout import default_model
    from warploco.rl.engine_mujoco import heading_frame

    if contacts not in ("kinematic", "mujoco"):
        raise GaitError(f"contacts must be 'kinematic' or 'mujoco', got {contacts!r}")
    model = default_model() if model is None else model
    name = str(rollout.path or "rollout")
    out = []
    for e in range(rollout.num_envs):
        ends = np.flatnonzero(rollout.done[:, e]) + 1
        bounds = [0, *[int(x) for x in ends if x < rollout.num_frames], rollout.num_frames]
        for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
            if b - a < min_frames:
                continue
            qpos = rollout.qpos[a:b, e]
            sites, contact = _sites_and_contacts(model, qpos, contact_max_dist)
            rel = sites - qpos[:, None, 0:3]
            ee_h = heading_frame(qpos[:, 3:7] / np.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True), rel)
            out.append(
                GaitSeries(
                    label=f"{name} env {int(rollout.env_ids[e])} episode {k}",
                    fps=rollout.fps,
                    root_pos=qpos[:, 0:3],
                    root_quat=qpos[:, 3:7],
                    q=qpos[:, 7:],
                    foot_pos=sites[:, 2:4],
                    contact=contact if contacts == "mujoco" else None,
                    ee_pos_h=ee_h,
                )
            )
    return out


# ------------------------------------------------------------------------------------------------
# The table


def bin_strides(series: Sequence[GaitSeries], edges: Sequence[float] = DEFAULT_SPEED_BINS) -> list[list[tuple]]:
    """Per speed bin ``[edges[i], edges[i + 1])``: the forward-walking strides as (series index, stride)."""
    bins: list[list[tuple]] = [[] for _ in range(len(edges) - 1)]
    for i, s in enumerate(series):
        for st in strides(s):
            v = st["speed"]
            if abs(st["lateral"]) > 0.5 * abs(v):
                continue
            k = int(np.searchsorted(edges, v, side="right")) - 1
            if 0 <= k < len(bins):
                bins[k].append((i, st))
    return bins


def _frames(series: Sequence[GaitSeries], members: list[tuple], attr: str) -> np.ndarray | None:
    if any(getattr(series[i], attr) is None for i, _ in members):
        return None
    parts = [getattr(series[i], attr)[st["start"] : st["stop"]] for i, st in members]
    return np.concatenate(parts) if parts else None


def bin_measures(
    series: Sequence[GaitSeries],
    *,
    edges: Sequence[float] = DEFAULT_SPEED_BINS,
    reference: Sequence[GaitSeries] | None = None,
    prior_library: np.ndarray | None = None,
    prior_cfg=None,
) -> list[dict]:
    """One row per speed bin (module docstring): ``speed_lo``, ``speed_hi``, ``strides``, the mean of
    each of :data:`MEASURES` (circular mean for ``arm_phase``; NaN with no stride), ``joint_w1``
    against ``reference``'s frames in the same bin (NaN without a reference or frames) and
    ``prior_phi`` (NaN without ``prior_library``/``prior_cfg`` or end effectors)."""
    if len(edges) < 2 or any(b <= a for a, b in zip(edges[:-1], edges[1:], strict=True)):
        raise GaitError(f"speed bin edges must be >= 2 increasing numbers, got {list(edges)}")
    bins = bin_strides(series, edges)
    ref_bins = bin_strides(reference, edges) if reference is not None else None
    rows = []
    for k, members in enumerate(bins):
        row: dict = {"speed_lo": float(edges[k]), "speed_hi": float(edges[k + 1]), "strides": len(members)}
        sts = [st for _, st in members]
        for m in MEASURES:
            vals = [st[m] for st in sts]
            if m == "arm_phase":
                row[m] = _circ_mean_deg(vals)
            else:
                row[m] = float(np.mean(vals)) if vals else math.nan
        row["arm_phase_defined"] = float(np.mean([np.isfinite(st["arm_phase"]) for st in sts])) if sts else math.nan
        q = _frames(series, members, "q")
        q_ref = _frames(reference, ref_bins[k], "q") if ref_bins is not None else None
        row["joint_w1"] = joint_distance(q, q_ref) if q is not None and q_ref is not None else math.nan
        ee = _frames(series, members, "ee_pos_h")
        if prior_library is not None and prior_cfg is not None and q is not None and ee is not None:
            row["prior_phi"] = float(prior_phi(q, ee, prior_library, prior_cfg).mean())
        else:
            row["prior_phi"] = math.nan
        rows.append(row)
    return rows


def pose_baseline_rows(
    q_pose: np.ndarray,
    ee_pose_h: np.ndarray | None,
    *,
    reference: Sequence[GaitSeries],
    edges: Sequence[float] = DEFAULT_SPEED_BINS,
    prior_library: np.ndarray | None = None,
    prior_cfg=None,
) -> list[dict]:
    """The parameter-free baseline of the distribution and prior columns: one pose held still
    (e.g. the default standing pose). Per bin: no strides (stride measures NaN), ``joint_w1`` of the
    point mass at ``q_pose`` (19,) against the reference's frames of the bin, ``prior_phi`` of the pose."""
    ref_bins = bin_strides(reference, edges)
    q_pose = np.asarray(q_pose, np.float64)[None]
    phi = math.nan
    if prior_library is not None and prior_cfg is not None and ee_pose_h is not None:
        phi = float(prior_phi(q_pose, np.asarray(ee_pose_h)[None], prior_library, prior_cfg)[0])
    rows = []
    for k in range(len(edges) - 1):
        row: dict = {"speed_lo": float(edges[k]), "speed_hi": float(edges[k + 1]), "strides": 0}
        row.update({m: math.nan for m in MEASURES})
        row["arm_phase_defined"] = math.nan
        q_ref = _frames(reference, ref_bins[k], "q")
        row["joint_w1"] = joint_distance(q_pose, q_ref) if q_ref is not None else math.nan
        row["prior_phi"] = phi
        rows.append(row)
    return rows


def leave_one_out_w1(series: Sequence[GaitSeries], edges: Sequence[float] = DEFAULT_SPEED_BINS) -> list[float]:
    """Per speed bin, the natural spread of a reference set itself: the mean over its series (with
    strides in the bin) of :func:`joint_distance` between that series' frames and the other series'
    frames of the bin [rad]; NaN with fewer than two such series. The floor a gait's ``joint_w1`` can
    be compared with (a set against itself reads 0)."""
    bins = bin_strides(series, edges)
    out = []
    for members in bins:
        owners = sorted({i for i, _ in members})
        if len(owners) < 2:
            out.append(math.nan)
            continue
        d = []
        for i in owners:
            q_i = _frames(series, [m for m in members if m[0] == i], "q")
            q_rest = _frames(series, [m for m in members if m[0] != i], "q")
            d.append(joint_distance(q_i, q_rest))
        out.append(float(np.mean(d)))
    return out


def all_strides(series: Sequence[GaitSeries]) -> list[dict]:
    """Every forward-walking stride (``|lateral| <= 0.5 speed``, speed > 0) of ``series``: for plots."""
    return [st for s in series for st in strides(s) if st["speed"] > 0 and abs(st["lateral"]) <= 0.5 * st["speed"]]


def strict_json_value(v):
    """NaN / Inf -> None (strict JSON); numpy scalars -> Python numbers."""
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v

"""The H1's policy step as a differentiable function of the PD target: C MuJoCo, linearised, in torch.

Eq. 1 is evaluated on the state the action produces. One policy step is ``decimation`` physics steps of
``sim.dt`` with the PD torques ``tau = clip(kp (q* - q) - kd qd, -lim, lim)`` recomputed every physics
step, ground contact included: exactly the env's step (:meth:`warploco.envs.h1_goal.H1GoalEnv.simulate`),
run by C MuJoCo on the env's own model (:func:`warploco.robot.build_spec`, the env's timestep and solver
iterations). The PD is expressed as MuJoCo position actuators (gain ``kp``, bias ``-kp q - kd qd``,
force clamped to the torque limit), so the control of a rollout is the PD target ``q*`` itself, held over
the physics steps, and whole batches run in :func:`mujoco.rollout.rollout` on several threads.

Why not a differentiable simulator: ``experiments/newton_h1_probe.py`` (results in
``experiments/results/newton_h1_probe.json``) tried Newton 1.8.0's Featherstone and SemiImplicit solvers
on the same H1; see that file for what they did. MuJoCo Warp's kernels are compiled without adjoints.

The differentiable step (:class:`LinearStep`): around an expansion target ``q*_0`` (the dynamics label,
below) the next state is MuJoCo's next state there plus its finite-difference Jacobian::

    q_next(q*)    = q_bar + B_q (q* - q*_0)                       (19 joint angles)
    root_next(q*) = root_bar * exp(B_w (q* - q*_0))               (root orientation, local rotation)

``B`` (22 x 19) is computed by forward differences through the same MuJoCo step (contacts, torque clamp
and all). The map is exact at ``q*_0`` in value and first derivative; the tests check both against
MuJoCo. Eq. 1 through it (:func:`next_state_loss`)::

    L = w_q |q_next - q_ref|^2 + w_e sum_e |FK(tilt(root_next), q_next)_e - e_ref_e|^2
        + w_r 4 |vec(tilt(root_ref)^-1 tilt(root_next))|^2

(``4 |vec|^2 = 4 sin^2(theta / 2)``, the squared chordal tilt angle: smooth at zero, ~theta^2), so the
root-orientation term depends on the action through ``B_w`` (the root is unactuated: only contacts and
the joints' reaction move it).

Dynamics labels (:func:`expert_targets`): the PD target that makes MuJoCo produce the reference's next
state as nearly as eq. 1 can tell, from a given state (a reference state for the reference pairs; a
state the actor visited for DAgger, the corrective expert). Initial guess by inverse dynamics
(``mujoco.mj_inverse`` at the finite-difference acceleration ``(qd_ref[t+1] - qd_t) / policy_dt``:
joint torques ``tau``, PD target ``q + (tau + kd qd) / kp``; the root rows of ``qfrc_inverse`` are the
*unactuated residual*, the wrench the reference needs on the pelvis that no joint can give, reported),
then Gauss-Newton / Levenberg-Marquardt iterations on the eq. 1 residual through the real MuJoCo step,
each with a finite-difference Jacobian; a step is kept only where it lowers the loss.

Differences from the MuJoCo Warp env (measured in tests/test_diffsim.py and reported by
:func:`compare_with_env`): same model, contact model, integrator (Euler, implicit joint damping) and PD;
C MuJoCo runs in float64 and MuJoCo Warp in float32, and the constraint solver warm start differs (the
env carries ``qacc_warmstart`` between steps; here every rollout starts cold, as the env does after
:meth:`~warploco.imitation.dagger.ReferenceRollout.start`).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np
import torch

from warploco import robot
from warploco.config import EnvCfg

log = logging.getLogger(__name__)

JAC_ROWS = robot.NUM_JOINTS + 3
"""Rows of the step Jacobian ``B``: 19 joint angles, then the root's local rotation vector (3)."""


class NonFiniteStep(ValueError):
    """A MuJoCo rollout or the differentiable step produced NaN / Inf (names the clip and frame)."""


def _where(clip_names, clip, frame, i) -> str:
    if clip is None:
        return f"sample {i}"
    c = int(clip[i])
    name = clip_names[c] if clip_names is not None else str(c)
    return f"clip {name!r} frame {int(frame[i]) if frame is not None else '?'}"


class PdDynamics:
    """The env's model in C MuJoCo with the PD as position actuators; batched policy steps.

    Args:
        env_cfg: Env config (physics step, decimation, solver iterations, collision options).
        nthread: Rollout threads (default: the CPU count, at most 16).
    """

    def __init__(self, env_cfg: EnvCfg | None = None, *, nthread: int | None = None) -> None:
        import mujoco

        self.env_cfg = cfg = env_cfg or EnvCfg()
        options = robot.SpecOptions(
            scene=True, self_collisions=cfg.sim.self_collisions, leg_collisions=cfg.sim.leg_collisions
        )
        m = robot.build_spec(robot.H1, options).compile()
        m.opt.timestep = cfg.sim.dt
        m.opt.iterations = cfg.sim.solver_iterations
        m.opt.ls_iterations = cfg.sim.ls_iterations
        self.kp = robot.H1.joint_array("kp").astype(np.float64)
        self.kd = robot.H1.joint_array("kd").astype(np.float64)
        self.torque_limit = robot.H1.joint_array("torque_limit").astype(np.float64)
        jids = [m.joint(n).id for n in robot.JOINT_NAMES]
        if [int(m.actuator_trnid[a, 0]) for a in range(m.nu)] != jids:
            raise ValueError("actuators must follow the robot's joint order")
        m.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
        m.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_AFFINE
        m.actuator_gainprm[:] = 0.0
        m.actuator_biasprm[:] = 0.0
        m.actuator_gainprm[:, 0] = self.kp
        m.actuator_biasprm[:, 1] = -self.kp
        m.actuator_biasprm[:, 2] = -self.kd
        m.actuator_ctrllimited[:] = 0
        m.actuator_forcelimited[:] = 1
        m.actuator_forcerange[:, 0] = -self.torque_limit
        m.actuator_forcerange[:, 1] = self.torque_limit
        self.model = m
        self.decimation = cfg.sim.decimation
        self.policy_dt = cfg.policy_dt
        self.nthread = max(1, min(16, nthread or os.cpu_count() or 1))
        self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        nstate = mujoco.mj_stateSize(m, self._spec)
        if nstate != 1 + m.nq + m.nv:
            raise ValueError(f"PdDynamics: unexpected full-physics state size {nstate} (nq {m.nq}, nv {m.nv})")
        self.nq, self.nv = m.nq, m.nv

    def step(self, qpos: np.ndarray, qvel: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One policy step from each state with PD target ``target`` [rad]. (n,26), (n,25), (n,19) ->
        ((n,26), (n,25)) float64. Rows that blow up come back non-finite (see :func:`check_finite`)."""
        from mujoco import rollout

        n = len(qpos)
        if n == 0:
            return np.zeros((0, self.nq)), np.zeros((0, self.nv))
        state = np.zeros((n, 1 + self.nq + self.nv))
        state[:, 1 : 1 + self.nq] = qpos
        state[:, 1 + self.nq :] = qvel
        ctrl = np.repeat(np.asarray(target, np.float64)[:, None, :], self.decimation, axis=1)
        out, _ = rollout.rollout(
            self.model, self._datas, state, ctrl, nstep=self.decimation, initial_warmstart=np.zeros((n, self.nv))
        )
        last = out[:, -1]
        return last[:, 1 : 1 + self.nq].copy(), last[:, 1 + self.nq :].copy()

    def inverse_targets(
        self, qpos: np.ndarray, qvel: np.ndarray, qvel_next: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse dynamics: the PD target whose (unclipped) torque gives the finite-difference
        acceleration ``(qvel_next - qvel) / policy_dt`` at ``(qpos, qvel)``, and the unactuated root
        residual ``qfrc_inverse[:6]`` [N, N m]. (n,19), (n,6)."""
        import mujoco

        m, d = self.model, self._datas[0]
        n = len(qpos)
        tau = np.zeros((n, robot.NUM_JOINTS))
        root = np.zeros((n, 6))
        for i in range(n):
            d.qpos[:] = qpos[i]
            d.qvel[:] = qvel[i]
            d.qacc[:] = (qvel_next[i] - qvel[i]) / self.policy_dt
            mujoco.mj_inverse(m, d)
            tau[i] = d.qfrc_inverse[6:]
            root[i] = d.qfrc_inverse[:6]
        target = qpos[:, 7:] + (tau + self.kd * qvel[:, 6:]) / self.kp
        return target, root


def check_finite(what: str, x: np.ndarray, *, clip=None, frame=None, clip_names=None) -> None:
    """``NonFiniteStep`` naming the first sample (clip and frame when given) whose row is not finite."""
    bad = ~np.isfinite(np.asarray(x).reshape(len(x), -1)).all(axis=1)
    if bad.any():
        i = int(np.nonzero(bad)[0][0])
        raise NonFiniteStep(
            f"{what}: non-finite result at {_where(clip_names, clip, frame, i)} ({int(bad.sum())} of {len(x)} "
            "samples): the configuration is unstable"
        )


# --------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), numpy and torch


def _qmul_np(a, b):
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
         aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1,
    )  # fmt: skip


def _qconj_np(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def local_rotvec_np(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Rotation vector of ``q0^-1 q1`` (local frame of ``q0``). (..., 4) -> (..., 3)."""
    r = _qmul_np(_qconj_np(q0), q1)
    r = np.where(r[..., :1] < 0, -r, r)
    s = np.linalg.norm(r[..., 1:], axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, r[..., :1])
    return np.where(s > 1e-12, r[..., 1:] * ang / np.maximum(s, 1e-12), 2.0 * r[..., 1:])


def qmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
         aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1,
    )  # fmt: skip


def qconj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (w, -x, -y, -z), from the tensor alone: no host constant to copy (which a CUDA graph
    capture refuses). (..., 4) -> (..., 4)."""
    return torch.cat([q[..., :1], -q[..., 1:]], -1)


def tilt(q: torch.Tensor) -> torch.Tensor:
    """Orientation with its heading removed, ``yaw(-heading) * q``. (..., 4) -> (..., 4)."""
    w, x, y, z = q.unbind(-1)
    yaw = torch.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    zero = torch.zeros_like(yaw)
    return qmul(torch.stack([torch.cos(-0.5 * yaw), zero, zero, torch.sin(-0.5 * yaw)], -1), q)


def tilt_err_sq(q_sim: torch.Tensor, q_ref: torch.Tensor) -> torch.Tensor:
    """``4 |vec(tilt(q_ref)^-1 tilt(q_sim))|^2`` = 4 sin^2(theta/2) [~rad^2], smooth. (..., 4) -> (...)."""
    a = qconj(tilt(q_ref))
    rel = qmul(a, tilt(q_sim))
    return 4.0 * rel[..., 1:].square().sum(-1) / rel.square().sum(-1)


def exp_local(q: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``q * exp(w)`` for a rotation vector ``w`` (local frame). (..., 4), (..., 3) -> (..., 4)."""
    ang = w.norm(dim=-1, keepdim=True)
    small = ang < 1e-8
    safe = torch.where(small, torch.ones_like(ang), ang)
    half = 0.5 * ang
    axis_s = torch.where(small, 0.5 * w, w * torch.sin(half) / safe)
    dq = torch.cat([torch.cos(half), axis_s], -1)
    return qmul(q, dq)


# --------------------------------------------------------------------------------------------
# The linearised step and eq. 1 on the next state


@dataclass(kw_only=True)
class Linearisation:
    """MuJoCo's next state at an expansion target and its Jacobian. n samples (numpy, float64)."""

    target: np.ndarray
    """Expansion PD target q*_0 [rad]. Shape: (n, 19)."""
    q_next: np.ndarray
    """Joint angles after the policy step at q*_0 [rad]. Shape: (n, 19)."""
    root_next: np.ndarray
    """Root orientation after the step at q*_0 (w, x, y, z). Shape: (n, 4)."""
    jac: np.ndarray
    """d(q_next, root local rotation) / d q*. Shape: (n, 22, 19)."""


def linearise(
    dyn: PdDynamics, qpos: np.ndarray, qvel: np.ndarray, target: np.ndarray, *, eps: float = 1e-3,
    clip=None, frame=None, clip_names=None,
) -> Linearisation:  # fmt: skip
    """MuJoCo's next state at ``target`` and its forward-difference Jacobian (step ``eps`` rad)."""
    n, na = target.shape
    k = na + 1
    tg = np.repeat(target[:, None, :], k, axis=1)
    tg[:, 1:, :] += eps * np.eye(na)[None]
    qp, _ = dyn.step(np.repeat(qpos, k, axis=0), np.repeat(qvel, k, axis=0), tg.reshape(n * k, na))
    qp = qp.reshape(n, k, -1)
    check_finite("MuJoCo policy step", qp, clip=clip, frame=frame, clip_names=clip_names)
    base = qp[:, 0]
    jac = np.zeros((n, JAC_ROWS, na))
    jac[:, :na, :] = np.swapaxes(qp[:, 1:, 7:] - base[:, None, 7:], 1, 2) / eps
    rv = local_rotvec_np(np.repeat(base[:, None, 3:7], na, axis=1), qp[:, 1:, 3:7])  # (n, na, 3)
    jac[:, na:, :] = np.swapaxes(rv, 1, 2) / eps
    return Linearisation(target=target.copy(), q_next=base[:, 7:].copy(), root_next=base[:, 3:7].copy(), jac=jac)


@dataclass(kw_only=True)
class StepTensors:
    """A :class:`Linearisation` on a torch device (float32), for batches."""

    target0: torch.Tensor
    q_bar: torch.Tensor
    root_bar: torch.Tensor
    jac: torch.Tensor


def linear_next_state(target: torch.Tensor, lin: StepTensors) -> tuple[torch.Tensor, torch.Tensor]:
    """The linearised step: ``(q_next (n,19), root_next (n,4))`` for PD targets ``target`` (n,19)."""
    d = target - lin.target0
    dx = torch.einsum("nij,nj->ni", lin.jac, d)
    na = target.shape[1]
    return lin.q_bar + dx[:, :na], exp_local(lin.root_bar, dx[:, na:])


@dataclass(kw_only=True)
class Weights:
    w_q: float = 1.0
    w_e: float = 1.0
    w_r: float = 1.0


def next_state_terms(
    q_next: torch.Tensor, root_next: torch.Tensor, q_ref: torch.Tensor, ee_ref: torch.Tensor,
    root_ref: torch.Tensor, fk,
) -> dict[str, torch.Tensor]:  # fmt: skip
    """Per-sample eq. 1 terms of a next state against the reference's next state: ``{"q", "e", "r"}`` (n,)."""
    zero = torch.zeros(q_next.shape[0], 3, device=q_next.device, dtype=q_next.dtype)
    tq = tilt(root_next)
    tq = tq / tq.norm(dim=-1, keepdim=True)
    ee = fk(zero, tq, q_next)
    return {
        "q": (q_next - q_ref).square().sum(1),
        "e": (ee - ee_ref).square().sum((1, 2)),
        "r": tilt_err_sq(root_next, root_ref),
    }


def total(terms: dict[str, torch.Tensor], w: Weights) -> torch.Tensor:
    return w.w_q * terms["q"] + w.w_e * terms["e"] + w.w_r * terms["r"]


def total_np(terms: dict[str, np.ndarray], w: Weights) -> np.ndarray:
    return w.w_q * terms["q"] + w.w_e * terms["e"] + w.w_r * terms["r"]


# --------------------------------------------------------------------------------------------
# Dynamics labels (the expert)


@dataclass(kw_only=True)
class ExpertResult:
    lin: Linearisation
    """Linearisation at the expert target (``lin.target``)."""
    loss: np.ndarray
    """Exact (MuJoCo) eq. 1 loss of the next state at the expert target. Shape: (n,)."""
    loss_initial: np.ndarray
    """The same for the inverse-dynamics initial guess. Shape: (n,)."""
    root_residual: np.ndarray
    """Unactuated root residual of inverse dynamics [N (3), N m (3)]. Shape: (n, 6)."""


def exact_terms(dyn, qpos, qvel, target, q_ref, ee_ref, root_ref, fk, **where) -> dict[str, np.ndarray]:
    """Eq. 1 terms (n,) of MuJoCo's next state from ``(qpos, qvel)`` under PD target ``target`` (numpy in/out)."""
    qp, _ = dyn.step(qpos, qvel, target)
    check_finite("MuJoCo policy step", qp, **where)
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        terms = next_state_terms(t(qp[:, 7:]), t(qp[:, 3:7]), t(q_ref), t(ee_ref), t(root_ref), fk)
    return {k: v.numpy().astype(np.float64) for k, v in terms.items()}


def expert_targets(
    dyn: PdDynamics, qpos: np.ndarray, qvel: np.ndarray, q_ref: np.ndarray, ee_ref: np.ndarray,
    root_ref: np.ndarray, qvel_ref: np.ndarray, fk, *, weights: Weights | None = None, iterations: int = 1,
    damping: float = 1e-3, max_step: float = 0.5, chunk: int = 4096, **where,
) -> ExpertResult:  # fmt: skip
    """The PD target whose MuJoCo step from ``(qpos, qvel)`` best reaches the reference's next state
    (``q_ref``, ``ee_ref``, ``root_ref``) by eq. 1: inverse-dynamics guess, then ``iterations``
    Levenberg-Marquardt steps on the eq. 1 residual through the linearised MuJoCo step (each kept only
    where the exact loss drops). ``fk``: a float32 :class:`~warploco.imitation.fk_torch.TorchFk` (CPU)."""
    w = weights or Weights()
    n = len(qpos)
    if n > chunk:
        parts = [
            expert_targets(
                dyn,
                qpos[s : s + chunk],
                qvel[s : s + chunk],
                q_ref[s : s + chunk],
                ee_ref[s : s + chunk],
                root_ref[s : s + chunk],
                qvel_ref[s : s + chunk],
                fk,
                weights=w,
                iterations=iterations,
                damping=damping,
                max_step=max_step,
                chunk=chunk,
                **{k: (v[s : s + chunk] if k != "clip_names" and v is not None else v) for k, v in where.items()},
            )  # fmt: skip
            for s in range(0, n, chunk)
        ]
        cat = lambda f: np.concatenate([getattr(p.lin, f) for p in parts])  # noqa: E731
        return ExpertResult(
            lin=Linearisation(**{f: cat(f) for f in ("target", "q_next", "root_next", "jac")}),
            loss=np.concatenate([p.loss for p in parts]),
            loss_initial=np.concatenate([p.loss_initial for p in parts]),
            root_residual=np.concatenate([p.root_residual for p in parts]),
        )
    lo, hi = robot.H1.joint_array("range").T
    target, root_res = dyn.inverse_targets(qpos, qvel, qvel_ref)
    target = np.clip(target, lo - 0.5, hi + 0.5)
    check_finite("inverse dynamics", target, **where)
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
    refs = (t(q_ref), t(ee_ref), t(root_ref))

    def loss_of(lin_t: StepTensors, tg: torch.Tensor) -> torch.Tensor:
        qn, rn = linear_next_state(tg, lin_t)
        return total(next_state_terms(qn, rn, *refs, fk), w)

    # Starting point: the best per sample of the inverse-dynamics target, PD to the next reference pose,
    # and that pose led by its one-step change (PD lags: the target has to lead the motion).
    guesses = [target, q_ref, q_ref + (q_ref - qpos[:, 7:])]
    losses = [total_np(exact_terms(dyn, qpos, qvel, np.clip(g, lo - 0.5, hi + 0.5), q_ref, ee_ref, root_ref, fk,
                                   **where), w) for g in guesses]  # fmt: skip
    loss0 = losses[0]
    best = np.argmin(np.stack(losses), axis=0)
    target = np.clip(np.stack(guesses)[best, np.arange(n)], lo - 0.5, hi + 0.5)
    lin = linearise(dyn, qpos, qvel, target, **where)
    loss = _loss_np(lin, refs, fk, w)
    for _ in range(iterations):
        lt = _tensors(lin)
        # Residual Jacobian of eq. 1 through the linearised step, by autograd per output (n x 34 x 19).
        tg = t(lin.target).requires_grad_(True)
        qn, rn = linear_next_state(tg, lt)
        zero = torch.zeros(n, 3)
        tq = tilt(rn)
        ee = fk(zero, tq / tq.norm(dim=-1, keepdim=True), qn)
        a = qconj(tilt(refs[2]))
        rel = qmul(a, tilt(rn))
        res = torch.cat([
            np.sqrt(w.w_q) * (qn - refs[0]), np.sqrt(w.w_e) * (ee - refs[1]).reshape(n, -1),
            np.sqrt(w.w_r) * 2.0 * rel[:, 1:] / rel.norm(dim=-1, keepdim=True),
        ], 1)  # fmt: skip
        rows = []
        for k in range(res.shape[1]):
            (g,) = torch.autograd.grad(res[:, k].sum(), tg, retain_graph=k < res.shape[1] - 1)
            rows.append(g)
        jr = torch.stack(rows, 1).double()  # (n, R, 19)
        r0 = res.detach().double()
        jtj = jr.transpose(1, 2) @ jr
        lam = damping * (jtj.diagonal(dim1=1, dim2=2).mean(-1, keepdim=True) + 1e-6)
        step = -torch.linalg.solve(jtj + lam[..., None] * torch.eye(jtj.shape[-1], dtype=jtj.dtype),
                                   (jr.transpose(1, 2) @ r0[..., None]))[..., 0]  # fmt: skip
        step = step.clamp(-max_step, max_step).numpy()
        cand = np.clip(lin.target + step, lo - 0.5, hi + 0.5)
        loss_c = total_np(exact_terms(dyn, qpos, qvel, cand, q_ref, ee_ref, root_ref, fk, **where), w)
        better = loss_c < loss
        if not better.any():
            break
        sub = np.nonzero(better)[0]
        sub_where = {k: v if v is None or isinstance(v, (list, tuple)) else v[sub] for k, v in where.items()}
        lin_c = linearise(dyn, qpos[sub], qvel[sub], cand[sub], **sub_where)
        for f in ("target", "q_next", "root_next", "jac"):
            getattr(lin, f)[sub] = getattr(lin_c, f)
        loss[sub] = loss_c[sub]
    return ExpertResult(lin=lin, loss=loss, loss_initial=loss0, root_residual=root_res)


def _tensors(lin: Linearisation, device: torch.device | str = "cpu") -> StepTensors:
    t = lambda x: torch.as_tensor(x, dtype=torch.float32, device=device)  # noqa: E731
    return StepTensors(target0=t(lin.target), q_bar=t(lin.q_next), root_bar=t(lin.root_next), jac=t(lin.jac))


def _loss_np(lin: Linearisation, refs, fk, w: Weights) -> np.ndarray:
    t = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        return total(next_state_terms(t(lin.q_next), t(lin.root_next), *refs, fk), w).numpy().astype(np.float64)


def _select(mask: np.ndarray, a: Linearisation, b: Linearisation) -> Linearisation:
    def pick(x, y):
        m = mask.reshape((-1,) + (1,) * (x.ndim - 1))
        return np.where(m, x, y)

    return Linearisation(**{f: pick(getattr(a, f), getattr(b, f)) for f in ("target", "q_next", "root_next", "jac")})

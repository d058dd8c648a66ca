"""A corrective expert that balances: predictive-sampling MPC from the state the robot is in (issue 17).

One-step dynamics labels (:func:`warploco.imitation.diffsim.expert_targets`) and a time-varying LQR
linearised at the reference (``experiments/tvlqr_probe.py``) do not keep the H1 up: the reference states are
out of contact, and one policy step (20 ms) is too short to see a fall coming. :class:`BatchedMpc` plans
``horizon`` policy steps ahead from each env's *current* state: ``samples`` plans of PD targets
``u_ff(t + j) + o_j`` (``u_ff``: the reference's inverse-dynamics targets; ``o`` piecewise constant over
``knot`` steps, Gaussian ``sigma`` around the env's previous best plan shifted by one step; one plan is that
previous best, one is ``u_ff`` itself), rolls them all out through the env's model, and returns the first
target of the cheapest plan (``temperature`` > 0: MPPI's cost-weighted mean). With ``iterations`` R > 1,
each step runs R such rounds, each sampling around the plan the previous round chose (4 rounds keep every env
up for the whole held-out CMU walk where 1 round keeps half). Cost per step::

    w_q mean_j (q_j - q_ref_j)^2 + w_up |up - up_ref|^2 + w_z (z - z_ref)^2 + w_fall [fallen]
      (+ w_v |v_xy - v_xy_ref|^2)

Rollouts run on one of two backends with the same model (the env's, PD as position actuators with the
torque clamp, :class:`~warploco.imitation.diffsim.PdDynamics`): ``"mujoco"`` (C MuJoCo,
``mujoco.rollout`` on every core, float64) or ``"warp"`` (MuJoCo Warp, all ``envs x samples`` worlds in one
batch on any Warp device: the GPU path). ``tests/test_mpc.py`` checks that both give the same rollouts and
that the expert keeps a real CMU walk up where zero action falls; measured closed-loop tables are in
``experiments/results/2026-12-20-issue17-mpc-dagger-cpu/``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from warploco import robot
from warploco.config import EnvCfg


@dataclass(kw_only=True)
class MpcCfg:
    samples: int = 64
    """Plans per env and step."""
    horizon: int = 20
    """Policy steps per plan."""
    knot: int = 5
    """Policy steps per piecewise-constant offset."""
    sigma: float = 0.1
    """Offset noise [rad]."""
    temperature: float = 0.0
    """0: the cheapest plan; > 0: MPPI weights ``exp(-cost / (temperature * std(cost)))``."""
    w_q: float = 10.0
    w_up: float = 10.0
    w_z: float = 10.0
    w_fall: float = 100.0
    seed: int = 0
    warm_start: bool = True
    """Centre the offsets on the env's previous best plan, shifted by one step (False: on zero, every call)."""
    iterations: int = 1
    """Planning rounds per step: each round samples around the previous round's chosen plan (round 1: the warm
    start, or zero). With ``warm_start=False`` this is the memoryless expert's substitute for the plan it
    would otherwise refine over successive steps."""
    w_v: float = 0.0
    """Weight of the root's horizontal velocity error against the reference's [(m/s)^2]."""
    frame_noise: bool = False
    """Draw each env's plan noise from a generator seeded by ``(seed, the env's reference frame)`` instead of one
    running generator. With ``warm_start=False`` the expert is then a deterministic function of the state and
    the frame: its label has no noise a student cannot see."""

    def validate(self) -> None:
        for name in ("samples", "horizon", "knot", "iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"MpcCfg.{name} must be >= 1, got {getattr(self, name)}")
        if self.samples < 2:
            raise ValueError(f"MpcCfg.samples must be >= 2 (the previous plan and u_ff), got {self.samples}")
        if not (self.sigma >= 0 and self.temperature >= 0 and self.w_v >= 0):
            raise ValueError(f"MpcCfg: sigma, temperature and w_v must be >= 0, got {self.sigma}, {self.temperature}, "
                             f"{self.w_v}")  # fmt: skip


class MujocoRollouts:
    """C MuJoCo backend (float64, every core of ``dyn``)."""

    def __init__(self, dyn):
        self.dyn = dyn
        self.device = torch.device("cpu")
        self.dtype = torch.float64

    def step(self, qpos: torch.Tensor, qvel: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        qp, qv = self.dyn.step(qpos.numpy(), qvel.numpy(), target.numpy())
        return torch.from_numpy(qp), torch.from_numpy(qv)


class WarpRollouts:
    """MuJoCo Warp backend: one batch of ``batch`` worlds on ``device`` (float32), the same model as
    :class:`MujocoRollouts`; every policy step starts with a cold constraint-solver warm start, as C MuJoCo's
    rollouts do."""

    def __init__(self, dyn, env_cfg: EnvCfg, batch: int, device: str):
        import mujoco
        import mujoco_warp as mjw

        from warploco.warp_setup import init_warp

        wp = init_warp()
        self.wp, self.mjw = wp, mjw
        mjm = dyn.model
        self.decimation = dyn.decimation
        self.wdev = wp.get_device(device)
        self.batch = batch
        with wp.ScopedDevice(self.wdev):
            self.m = mjw.put_model(mjm)
            self.d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=batch, nconmax=env_cfg.sim.nconmax,
                                  njmax=env_cfg.sim.njmax)  # fmt: skip
        self.qpos, self.qvel = wp.to_torch(self.d.qpos), wp.to_torch(self.d.qvel)
        self.ctrl, self.warm = wp.to_torch(self.d.ctrl), wp.to_torch(self.d.qacc_warmstart)
        self.device = self.qpos.device
        self.dtype = torch.float32

    def step(self, qpos: torch.Tensor, qvel: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = len(qpos)
        if n > self.batch:
            raise ValueError(f"WarpRollouts: {n} states for a batch of {self.batch} worlds")
        self.qpos[:n] = qpos
        self.qvel[:n] = qvel
        self.ctrl[:n] = target
        self.warm.zero_()
        with self.wp.ScopedDevice(self.wdev):
            for _ in range(self.decimation):
                self.mjw.step(self.m, self.d)
        return self.qpos[:n].clone(), self.qvel[:n].clone()


def _up(quat: torch.Tensor) -> torch.Tensor:
    q = quat / quat.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


class BatchedMpc:
    """The expert for ``num_envs`` envs on a motion library (see the module docstring)."""

    def __init__(self, lib, num_envs: int, env_cfg: EnvCfg | None = None, cfg: MpcCfg | None = None, *,
                 backend: str = "mujoco", device: str = "cpu"):  # fmt: skip
        from warploco.imitation import diffsim as DS
        from warploco.imitation import pretrain as P

        self.cfg = cfg = cfg or MpcCfg()
        cfg.validate()
        env_cfg = env_cfg or EnvCfg()
        if backend not in ("mujoco", "warp"):
            raise ValueError(f"BatchedMpc: backend {backend!r}: expected 'mujoco' or 'warp'")
        dyn = DS.PdDynamics(env_cfg)  # the model of both backends, and the inverse dynamics below
        if backend == "mujoco":
            self.sim = MujocoRollouts(dyn)
        else:
            self.sim = WarpRollouts(dyn, env_cfg, num_envs * cfg.samples, device)
        dev, dt = self.sim.device, self.sim.dtype
        frames = np.arange(lib.num_frames)
        last = (lib.clip_start + lib.clip_length - 1)[P.clip_of(lib, frames)]
        qpos, qvel = lib.qpos_qvel(frames)
        u_ff, _ = dyn.inverse_targets(qpos, qvel, qvel[np.minimum(frames + 1, last)])
        t = lambda x, d=dt: torch.as_tensor(np.asarray(x), dtype=d, device=dev)  # noqa: E731
        self.last, self.qpos_ref, self.u_ff = t(last, torch.int64), t(qpos), t(u_ff)
        self.vxy_ref = t(qvel[:, :2])
        self.up_ref = _up(self.qpos_ref[:, 3:7])
        self.num_envs = num_envs
        self.gen = torch.Generator(device=dev).manual_seed(cfg.seed)
        self.best = torch.zeros(num_envs, cfg.horizon, robot.NUM_JOINTS, dtype=dt, device=dev)
        tc = env_cfg.terminations
        self.min_h, self.cos_max = tc.min_base_height, math.cos(tc.max_tilt)
        self.q0 = t(robot.H1.default_joint_pos)
        self.scale, self.clip = env_cfg.control.action_scale, env_cfg.control.action_clip
        self.last_cost: torch.Tensor | None = None
        """Costs of the last call's plans (its last planning round), (E, samples)."""

    def reset(self, envs=None) -> None:
        """Forget the previous plans of ``envs`` (all by default): after a restart."""
        if envs is None:
            self.best.zero_()
        else:
            self.best[torch.as_tensor(np.asarray(envs), device=self.best.device)] = 0.0

    def _clip_targets(self, target: torch.Tensor) -> torch.Tensor:
        return self.q0 + self.scale * torch.clamp((target - self.q0) / self.scale, -self.clip, self.clip)

    def _noise(self, f: torch.Tensor, it: int) -> torch.Tensor:
        """Offset noise (E, samples, knots, 19) of planning round ``it``."""
        c, dev, dt = self.cfg, self.sim.device, self.sim.dtype
        shape = (c.samples, -(-c.horizon // c.knot), robot.NUM_JOINTS)
        if not c.frame_noise:
            return c.sigma * torch.randn(len(f), *shape, generator=self.gen, device=dev, dtype=dt)
        g = torch.Generator(device=dev)
        return c.sigma * torch.stack([
            torch.randn(shape, generator=g.manual_seed(c.seed * 1_000_003 + int(fi) + 7_919_017 * it), device=dev,
                        dtype=dt)
            for fi in f.tolist()
        ])  # fmt: skip

    def _plan_costs(self, ff: torch.Tensor, nxt: torch.Tensor, x0: torch.Tensor, v0: torch.Tensor,
                    off: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """Costs (E, samples) of the offset plans ``off`` (E, samples, H, 19) around the feedforward targets ``ff``
        (E, H, 19) from the states ``x0``, ``v0`` (one row per plan, E * samples); ``nxt`` (E * samples, H): the
        reference frame each step reaches."""
        c, dev, dt = self.cfg, self.sim.device, self.sim.dtype
        e, n = off.shape[:2]
        x, v = x0, v0
        cost = torch.zeros(e * n, dtype=dt, device=dev)
        for j in range(c.horizon):
            tg = self._clip_targets(ff[:, j][:, None] + off[:, :, j]).reshape(e * n, -1)
            x, v = self.sim.step(x, v, tg)
            r = nxt[:, j]
            ok = torch.isfinite(x).all(1) & torch.isfinite(v).all(1)
            x = torch.where(ok[:, None], x, self.qpos_ref[r])
            v = torch.where(ok[:, None], v, torch.zeros_like(v))
            up = _up(x[:, 3:7])
            fallen = (x[:, 2] < self.min_h) | (up[:, 2] < self.cos_max) | ~ok
            cost += (c.w_q * (x[:, 7:] - self.qpos_ref[r, 7:]).square().mean(1)
                     + c.w_up * (up - self.up_ref[r]).square().sum(1)
                     + c.w_z * (x[:, 2] - self.qpos_ref[r, 2]).square() + c.w_fall * fallen)  # fmt: skip
            if c.w_v > 0:
                cost += c.w_v * (v[:, :2] - self.vxy_ref[r]).square().sum(1)
        return cost.reshape(e, n)

    @torch.no_grad()
    def __call__(self, frames, qpos, qvel) -> np.ndarray:
        """PD targets (E, 19) for envs in states ``qpos`` (E, 26), ``qvel`` (E, 25) at global ``frames`` (E,)."""
        c, dev, dt = self.cfg, self.sim.device, self.sim.dtype
        f = torch.as_tensor(np.asarray(frames), dtype=torch.int64, device=dev)
        e, h = len(f), c.horizon
        if e != self.num_envs:
            raise ValueError(f"BatchedMpc: {e} states for {self.num_envs} envs")
        idx = torch.minimum(f[:, None] + torch.arange(h, device=dev)[None], self.last[f][:, None])  # (E, H)
        if not c.warm_start:
            self.best.zero_()
        centre = self.best
        # the same in every planning round: the states (one row per plan), feedforward targets, frames reached
        n = c.samples
        x0 = torch.as_tensor(np.asarray(qpos), dtype=dt, device=dev).repeat_interleave(n, 0)
        v0 = torch.as_tensor(np.asarray(qvel), dtype=dt, device=dev).repeat_interleave(n, 0)
        ff, nxt = self.u_ff[idx], torch.minimum(idx + 1, self.last[idx]).repeat_interleave(n, 0)
        for it in range(c.iterations):
            off = centre[:, None] + self._noise(f, it).repeat_interleave(c.knot, dim=2)[:, :, :h]  # (E, N, H, 19)
            off[:, 0] = centre
            off[:, 1] = 0.0
            cost = self._plan_costs(ff, nxt, x0, v0, off)
            if c.temperature > 0:
                rel = cost - cost.min(1, keepdim=True).values
                spread = rel.std(1, keepdim=True).clamp_min(1e-9)
                w = torch.softmax(-rel / (c.temperature * spread), dim=1)
                centre = torch.einsum("en,enhj->ehj", w, off)
            else:
                centre = off[torch.arange(e, device=dev), cost.argmin(1)]  # (E, H, 19)
        chosen = centre
        self.best = torch.cat([chosen[:, 1:], chosen[:, -1:]], 1)
        self.last_cost = cost
        return self._clip_targets(ff[:, 0] + chosen[:, 0]).double().cpu().numpy()


class MpcEnsemble:
    """The mean PD target of ``len(experts)`` independent :class:`BatchedMpc` (own seeds, own warm-start plans)
    in the same states: a lower-variance label of the same planner (its label noise falls as 1 / K), at K
    times the cost. The interface of :class:`BatchedMpc` (``__call__``, ``reset``, ``num_envs``)."""

    def __init__(self, experts: list[BatchedMpc]):
        if not experts or len({e.num_envs for e in experts}) != 1:
            counts = [e.num_envs for e in experts]
            raise ValueError(f"MpcEnsemble: expected >= 1 experts of one env count, got {counts}")
        self.experts = list(experts)
        self.num_envs = experts[0].num_envs

    def reset(self, envs=None) -> None:
        for e in self.experts:
            e.reset(envs)

    def __call__(self, frames, qpos, qvel) -> np.ndarray:
        return np.mean([e(frames, qpos, qvel) for e in self.experts], axis=0)

"""H1GoalEnv: thousands of H1s stepped by MuJoCo Warp, everything around the physics done by the
Warp kernels of :mod:`warploco.kernels`.

One code path for every device: :meth:`H1GoalEnv.simulate` launches the whole policy step (action
processing, ``decimation`` x (PD torques + ``mujoco_warp.step``), state checks, end effectors,
terminations, motion prior, rewards, resets, goals, observations). :meth:`capture` records it once
in a graph (a CUDA graph on the GPU; Warp's CPU graph on the CPU) and :meth:`step` replays it.
Buffers are allocated once and never rebound, so graph pointers stay valid; torch sees them
through ``wp.to_torch`` views (:attr:`obs`, :attr:`reward`, ...), updated in place every step.

Non-finite actions: entries that are NaN/Inf are replaced by 0 and counted
(``extras["log"]["Env/nonfinite_actions"]``) when ``cfg.control.nonfinite_action == "zero"``
(the default); with ``"error"`` :meth:`step` raises ``ValueError`` instead.
Non-finite physics state (NaN/Inf in qpos/qvel): that env is reset inside the step and counted
(``Env/nonfinite_states``); other envs are untouched.

Domain randomisation (``cfg.domain_rand.enabled``, the ``robust`` preset; :mod:`warploco.kernels.randomize`):
per-world friction, masses, pelvis centre of mass, joint damping and armature (drawn once, here);
per-episode PD gains, motor strength and action latency; pushes on the pelvis; noise on the policy
observation of every step (not on the observations :meth:`reset` / :meth:`set_command` return).
Off: none of it runs and the env is the nominal one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from warploco import robot as robot_mod
from warploco.envs.config import EnvCfg, from_dict
from warploco.kernels import commands as k_cmd
from warploco.kernels import contacts as k_con
from warploco.kernels import control as k_ctrl
from warploco.kernels import ground as k_ground
from warploco.kernels import kinematics as k_kin
from warploco.kernels import observations as k_obs
from warploco.kernels import prior as k_prior
from warploco.kernels import randomize as k_rand
from warploco.kernels import resets as k_reset
from warploco.kernels import rewards as k_rew
from warploco.kernels import terminations as k_term
from warploco.warp_setup import init_warp, resolve_device

log = logging.getLogger(__name__)

wp = init_warp()
import mujoco_warp as mjw  # noqa: E402  (after Warp's cache is configured)


@dataclass(frozen=True)
class EnvLayout:
    """Sizes of the environment's tensors."""

    num_envs: int
    num_actions: int
    policy_obs_dim: int
    critic_obs_dim: int
    command_dim: int
    num_end_effectors: int
    reward_terms: tuple[str, ...]


class H1GoalEnv:
    """Batched Unitree H1 following goals g = (vx*, vy*, yaw_rate*, p_L*, p_R*) (eq. 2), rewarded by eq. 4.

    Args:
        cfg: The configuration (an :class:`EnvCfg`, or a nested dict checked by ``from_dict``).
        num_envs: Number of parallel environments (MuJoCo Warp worlds), > 0.
        device: ``cpu``, ``cuda:N`` (default: CUDA when present).
        motion_lib: Optional :class:`warploco.imitation.motion_lib.MotionLibrary`: gives the motion
            prior's reference frames (``cfg.prior.reference == "library"``, the default: without a
            library and with a prior weight > 0 the env raises ``ValueError``), the reachable set of
            hand goals and reference-state initialisation (``cfg.resets.reference_prob``).
        robot: The robot description (default: the H1).
        use_graph: Capture the step in a graph and replay it (default). ``False`` launches eagerly
            (same kernels, same results).
    """

    def __init__(
        self,
        cfg: EnvCfg | dict | None = None,
        num_envs: int = 1024,
        device: str | None = None,
        *,
        motion_lib=None,
        robot: robot_mod.RobotDescription = robot_mod.H1,
        use_graph: bool = True,
    ) -> None:
        if isinstance(cfg, dict):
            cfg = from_dict(EnvCfg, cfg)
        cfg = cfg or EnvCfg()
        if not isinstance(cfg, EnvCfg):
            raise ValueError(f"cfg must be an EnvCfg or a dict, got {type(cfg).__name__}")
        cfg.validate()
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs <= 0:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        _check_prior_reference(cfg, motion_lib)
        self.cfg = cfg
        self.num_envs = int(num_envs)
        self.device = resolve_device(device)
        self.robot = robot
        self.use_graph = use_graph
        self._graph = None
        self.torch_device = (
            torch.device("cuda", wp.get_device(self.device).ordinal) if "cuda" in self.device else torch.device("cpu")
        )
        with wp.ScopedDevice(self.device):
            self._build_model()
            self._build_buffers(motion_lib)
            self._warm_up_and_reset()

    # ------------------------------------------------------------------------------------------
    # Construction

    def _build_model(self) -> None:
        cfg, robot = self.cfg, self.robot
        options = robot_mod.SpecOptions(
            scene=True, self_collisions=cfg.sim.self_collisions, leg_collisions=cfg.sim.leg_collisions
        )
        spec = robot_mod.build_spec(robot, options)
        mjm = spec.compile()
        mjm.opt.timestep = cfg.sim.dt
        mjm.opt.iterations = cfg.sim.solver_iterations
        mjm.opt.ls_iterations = cfg.sim.ls_iterations
        self.mj_model = mjm
        mjd = mujoco.MjData(mjm)
        mujoco.mj_resetDataKeyframe(mjm, mjd, mjm.key("stand").id)
        mujoco.mj_forward(mjm, mjd)
        dr = cfg.domain_rand.enabled
        self.model = mjw.put_model(mjm, batch_sizes=k_rand.batch_sizes(self.num_envs) if dr else None)
        # Hitting the iteration limits is normal in contact-rich falls; it is logged
        # ("Sim/solver_iterations_max") instead of printed from the kernels every step.
        self.model.opt.warn_overflow &= ~(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
        self.data = mjw.put_data(mjm, mjd, nworld=self.num_envs, nconmax=cfg.sim.nconmax, njmax=cfg.sim.njmax)

        names = robot.joint_names
        jids = [mjm.joint(n).id for n in names]
        self.qpos_adr = wp.array(np.asarray(mjm.jnt_qposadr[jids], np.int32), dtype=wp.int32)
        self.dof_adr = wp.array(np.asarray(mjm.jnt_dofadr[jids], np.int32), dtype=wp.int32)
        act_joint = [mjm.actuator_trnid[a, 0] for a in range(mjm.nu)]
        if act_joint != jids:
            raise ValueError("actuators must follow the robot's joint order")
        f32 = lambda x: wp.array(np.asarray(x, np.float32), dtype=wp.float32)  # noqa: E731
        self.default_q = f32(robot.default_joint_pos)
        self.kp = f32(robot.joint_array("kp"))
        self.kd = f32(robot.joint_array("kd"))
        self.torque_limit = f32(robot.joint_array("torque_limit"))
        rng_lim = robot.joint_array("range")
        self.joint_lower = f32(rng_lim[:, 0])
        self.joint_upper = f32(rng_lim[:, 1])
        self.default_qpos = f32(mjm.key("stand").qpos)
        site_ids = [mjm.site(n).id for n in robot_mod.END_EFFECTOR_SITES]
        self.ee_site_ids = wp.array(np.asarray(site_ids, np.int32), dtype=wp.int32)
        self.ee_site_body = wp.array(np.asarray(mjm.site_bodyid[site_ids], np.int32), dtype=wp.int32)
        self.root_body = int(mjm.body(robot_mod.ROOT_BODY).id)
        self.geom_foot = wp.array(k_con.foot_geom_map(mjm, robot_mod.FOOT_BODIES), dtype=wp.int32)
        self.floor_geom = int(mjm.geom(robot_mod.FLOOR_GEOM).id)
        soft_lo, soft_hi, dev_w = k_rew.shaping_joint_arrays(cfg.rewards, robot.joint_names, rng_lim)
        self.soft_lower, self.soft_upper, self.deviation_weight = f32(soft_lo), f32(soft_hi), f32(dev_w)

    def _build_buffers(self, motion_lib) -> None:
        cfg, n = self.cfg, self.num_envs
        na = self.robot.num_joints
        ne = len(robot_mod.END_EFFECTOR_SITES)
        nt = len(k_rew.REWARD_TERMS)
        z = lambda *shape, dtype=wp.float32: wp.zeros(shape, dtype=dtype)  # noqa: E731
        self.layout = EnvLayout(
            num_envs=n,
            num_actions=na,
            policy_obs_dim=k_obs.POLICY_OBS_DIM,
            critic_obs_dim=k_obs.CRITIC_OBS_DIM,
            command_dim=k_cmd.COMMAND_DIM,
            num_end_effectors=ne,
            reward_terms=tuple(k_rew.REWARD_TERMS),
        )
        # Actions
        self.action_in = z(n, na)
        self.action = z(n, na)
        self.last_action = z(n, na)
        self.last_last_action = z(n, na)
        self.nonfinite_action_count = z(n, dtype=wp.int32)
        # Derived state
        self.base_lin_vel_h = z(n, dtype=wp.vec3)
        self.base_ang_vel_b = z(n, dtype=wp.vec3)
        self.yaw_rate = z(n)
        self.projected_gravity = z(n, dtype=wp.vec3)
        self.heading = z(n)
        self.ee_pos_h = z(n, ne, dtype=wp.vec3)
        self.ee_pos_w = z(n, ne, dtype=wp.vec3)
        self.ee_vel_w = z(n, ne, dtype=wp.vec3)
        self._ee_vel_scratch = z(n, ne, dtype=wp.vec3)
        # Terminations
        self.nonfinite = z(n, dtype=wp.bool)
        self.nonfinite_state_count = z(n, dtype=wp.int32)
        self.fall_count = z(n, dtype=wp.int32)
        self.terminated = z(n, dtype=wp.bool)
        self.time_out = z(n, dtype=wp.bool)
        self.reset_buf = z(n, dtype=wp.bool)
        self.episode_length = z(n, dtype=wp.int32)
        self.last_episode_length = z(n, dtype=wp.int32)
        # Rewards
        self.reward = z(n)
        self.reward_terms = z(n, nt)
        self.episode_sums = z(n, nt)
        self.last_episode_sums = z(n, nt)
        self.errors = z(n, 3)
        # Feet
        self.foot_contact = z(n, 2, dtype=wp.bool)
        self.feet_air_time = z(n, 2)
        self.feet_contact_time = z(n, 2)
        # Goals
        self.command = z(n, k_cmd.COMMAND_DIM)
        self.command_timer = z(n)
        # Observations
        self.obs_policy = z(n, k_obs.POLICY_OBS_DIM)
        self.obs_critic = z(n, k_obs.CRITIC_OBS_DIM)
        # Random state: one PCG stream per env
        self.rng_state = z(n, dtype=wp.uint32)
        k_reset.seed_rng(cfg.seed, self.rng_state)
        self._all_envs = wp.array(np.ones(n, dtype=bool), dtype=wp.bool)

        # Params
        self.default_hands = k_cmd.default_hand_positions(self.mj_model)
        self.command_params = k_cmd.command_params(cfg.commands, cfg.policy_dt, self.default_hands)
        self.obs_params = k_obs.obs_params(cfg.observations)
        self.reward_params = k_rew.reward_params(cfg.rewards, cfg.policy_dt)
        self.shaping_params = k_rew.shaping_params(cfg.rewards, cfg.policy_dt)
        self.term_params = k_term.termination_params(cfg.terminations, cfg.max_episode_length)

        # Motion library: prior frames, hand goals, reference states
        self.motion_lib = motion_lib
        stand_qpos = np.asarray(self.default_qpos.numpy(), np.float64)[None]
        if motion_lib is not None:
            hand = motion_lib.hand_targets()
            ref_qpos, ref_qvel = motion_lib.qpos_qvel(np.arange(motion_lib.num_frames))
            if tuple(motion_lib.body_names) != robot_mod.END_EFFECTOR_SITES:
                raise ValueError(
                    f"motion library body_names {motion_lib.body_names}, expected {robot_mod.END_EFFECTOR_SITES}"
                )
            ref_ee_h = motion_lib.end_effectors_heading()
        else:
            c = cfg.commands
            hand = k_cmd.default_hand_targets(c.num_hand_targets, c.hand_target_seed, joint_radius=c.hand_joint_radius)
            ref_qpos, ref_qvel = stand_qpos, np.zeros((1, self.mj_model.nv))
            ref_ee_h = _standing_ee_heading(self.mj_model)
        # Easiest goals first: the hand curriculum draws from the first fraction of the set, ordered
        # by distance from the typical hands: the library's median pair (where a human holds them,
        # and where the motion prior pulls the arms), else the default pose's hands.
        hand = np.asarray(hand)
        centre = np.median(hand, axis=0) if motion_lib is not None else self.default_hands
        c = cfg.commands
        if c.workspace_hand_targets > 0:
            # The documented reachable workspace and the default-pose pair join the set, and the
            # curriculum starts at the default hands (the strict gate's non-reach target).
            ws = k_cmd.default_hand_targets(
                c.workspace_hand_targets, c.hand_target_seed, joint_radius=c.hand_joint_radius
            )
            rows = [self.default_hands[None], ws] + ([hand] if motion_lib is not None else [])
            hand = np.concatenate([np.asarray(r, np.float32) for r in rows], axis=0)
            centre = self.default_hands
        hand = k_cmd.order_by_distance(hand, centre)
        self.hand_targets = wp.array(np.asarray(hand, np.float32), dtype=wp.vec3)
        self._curriculum_step = 0
        self._hand_fraction_value = self._hand_fraction_at(0)
        self.hand_fraction = wp.array([self._hand_fraction_value], dtype=wp.float32)
        self.ref_qpos = wp.array(np.asarray(ref_qpos, np.float32), dtype=wp.float32)
        self.ref_qvel = wp.array(np.asarray(ref_qvel, np.float32), dtype=wp.float32)
        num_ref = self.ref_qpos.shape[0] if motion_lib is not None else 0
        self.reset_params = k_reset.reset_params(cfg.resets, num_ref=num_ref)
        self.ground_params = k_ground.ground_params(self.mj_model, cfg.resets.ground_clearance)
        self.reset_lift = z(n)
        # Prior library: the same feature kernel on (evenly subsampled) reference frames, or the
        # standing pose alone (cfg.prior.reference, checked in __init__).
        if cfg.prior.reference == "standing_pose":
            prior_qpos, prior_ee_h = stand_qpos, _standing_ee_heading(self.mj_model)
        else:
            prior_qpos, prior_ee_h = ref_qpos, ref_ee_h
        m = len(prior_qpos)
        pick = np.unique(np.linspace(0, m - 1, min(m, cfg.prior.max_frames)).round().astype(np.int64))
        lib_qpos = wp.array(np.asarray(prior_qpos, np.float32)[pick], dtype=wp.float32)
        lib_ee = wp.array(np.asarray(prior_ee_h, np.float32)[pick], dtype=wp.vec3)
        self.prior_library = z(len(pick), k_prior.feature_dim(na, 4))
        k_prior.prior_features(
            lib_qpos, self.qpos_adr, lib_ee, cfg.prior.joint_weight, cfg.prior.ee_weight, self.prior_library
        )
        self.prior_feat = z(n, k_prior.feature_dim(na, 4))
        self.prior_phi = z(n)
        self._build_domain_rand()

        # torch views (zero-copy; never rebound)
        t = wp.to_torch
        self.obs = {"policy": t(self.obs_policy), "critic": t(self.obs_critic)}
        self.reward_t = t(self.reward)
        self.terminated_t = t(self.terminated)
        self.time_out_t = t(self.time_out)
        self.reset_t = t(self.reset_buf)
        self.episode_length_t = t(self.episode_length)
        self.errors_t = t(self.errors)
        self._action_in_t = t(self.action_in)
        self._command_t = t(self.command)

    def _build_domain_rand(self) -> None:
        """Buffers of the domain randomisation; with it on, draw every world's model fields now."""
        cfg, n, na = self.cfg, self.num_envs, self.robot.num_joints
        self.domain_rand = cfg.domain_rand.enabled
        if not self.domain_rand:
            self.applied_action = self.action
            return
        z = lambda *shape, dtype=wp.float32: wp.zeros(shape, dtype=dtype)  # noqa: E731
        self.dr_params = k_rand.domain_rand_params(cfg.domain_rand, cfg.policy_dt, cfg.observations)
        self.dr_rng = z(n, dtype=wp.uint32)
        k_reset.seed_rng((cfg.seed + k_rand.RNG_SALT) % 2**31, self.dr_rng)
        self.applied_action = z(n, na)
        self.action_hist = z(n, k_rand.MAX_LATENCY + 1, na)
        self.kp_scale = wp.ones((n, na), dtype=wp.float32)
        self.kd_scale = wp.ones((n, na), dtype=wp.float32)
        self.motor_strength = wp.ones((n, na), dtype=wp.float32)
        self.latency = z(n, dtype=wp.int32)
        self.push_timer = z(n, dtype=wp.int32)
        self.push_left = z(n, dtype=wp.int32)
        self.push_vec = z(n, dtype=wp.vec3)
        k_rand.randomize_model(self.dr_params, self.mj_model, self.model, self.dof_adr, self.root_body, self.dr_rng)

    def _warm_up_and_reset(self) -> None:
        # One eager pass compiles every kernel (MuJoCo Warp builds some on first call); it must run
        # before a graph capture. Its effects are then wiped by a full reset.
        self.simulate()
        for buf in (self.nonfinite_action_count, self.nonfinite_state_count, self.fall_count):
            buf.zero_()
        k_reset.seed_rng(self.cfg.seed, self.rng_state)
        self._reset_envs(self._all_envs)
        self.last_episode_length.zero_()
        self.last_episode_sums.zero_()
        wp.synchronize_device(self.device)

    # ------------------------------------------------------------------------------------------
    # The step

    def simulate(self) -> None:
        """Launch one policy step on the current buffers (what :meth:`capture` records)."""
        cfg, m, d = self.cfg, self.model, self.data
        k_ctrl.process_actions(self.action_in, cfg.control.action_clip, self.action, self.nonfinite_action_count)
        if self.domain_rand:
            k_rand.delay_actions(self.action, self.latency, self.action_hist, self.applied_action)
            k_rand.pushes(
                self.dr_params,
                self.root_body,
                self.dr_rng,
                self.push_timer,
                self.push_left,
                self.push_vec,
                d.qpos,
                d.xfrc_applied,
            )
        for _ in range(cfg.sim.decimation):
            if self.domain_rand:
                k_rand.pd_torques_scaled(
                    d.qpos,
                    d.qvel,
                    self.applied_action,
                    self.qpos_adr,
                    self.dof_adr,
                    self.default_q,
                    self.kp,
                    self.kd,
                    self.torque_limit,
                    cfg.control.action_scale,
                    self.kp_scale,
                    self.kd_scale,
                    self.motor_strength,
                    d.ctrl,
                )
            else:
                k_ctrl.pd_torques(
                    d.qpos,
                    d.qvel,
                    self.action,
                    self.qpos_adr,
                    self.dof_adr,
                    self.default_q,
                    self.kp,
                    self.kd,
                    self.torque_limit,
                    cfg.control.action_scale,
                    d.ctrl,
                )
            mjw.step(m, d)
        k_term.sanitize_state(d.qpos, d.qvel, self.default_qpos, self.nonfinite, self.nonfinite_state_count)
        if cfg.sim.refresh_kinematics:
            mjw.kinematics(m, d)
            mjw.com_pos(m, d)
            mjw.com_vel(m, d)
        k_kin.base_state(
            d.qpos,
            d.qvel,
            self.base_lin_vel_h,
            self.base_ang_vel_b,
            self.yaw_rate,
            self.projected_gravity,
            self.heading,
        )
        self._end_effectors(self.ee_vel_w)
        k_term.check_terminations(
            self.term_params,
            d.qpos,
            self.nonfinite,
            self.episode_length,
            self.terminated,
            self.time_out,
            self.reset_buf,
            self.fall_count,
        )
        k_prior.prior_features(
            d.qpos, self.qpos_adr, self.ee_pos_h, cfg.prior.joint_weight, cfg.prior.ee_weight, self.prior_feat
        )
        k_prior.motion_prior(self.prior_feat, self.prior_library, cfg.prior.sigma, self.prior_phi)
        k_con.foot_contacts(
            self.geom_foot,
            self.floor_geom,
            cfg.rewards.contact_max_dist,
            d.nacon,
            d.contact.geom,
            d.contact.worldid,
            d.contact.dist,
            self.foot_contact,
        )
        k_con.feet_timers(
            cfg.policy_dt, self.foot_contact, self.episode_length, self.feet_air_time, self.feet_contact_time
        )
        k_rew.shaping_terms(
            self.shaping_params,
            self.qpos_adr,
            self.default_q,
            self.soft_lower,
            self.soft_upper,
            self.deviation_weight,
            d.qpos,
            d.qvel,
            self.projected_gravity,
            self.base_ang_vel_b,
            self.command,
            self.foot_contact,
            self.feet_air_time,
            self.feet_contact_time,
            self.ee_vel_w,
            d.ctrl,
            self.reward_terms,
        )
        k_rew.smoothness_terms(
            cfg.rewards, cfg.policy_dt, self.action, self.last_action, self.last_last_action, self.reward_terms
        )
        k_rew.compute_rewards(
            self.reward_params,
            self.base_lin_vel_h,
            self.yaw_rate,
            self.command,
            self.ee_pos_h,
            self.action,
            self.last_action,
            self.prior_phi,
            self.terminated,
            self.reward,
            self.reward_terms,
            self.episode_sums,
            self.errors,
        )
        wp.copy(self.last_last_action, self.last_action)
        wp.copy(self.last_action, self.action)
        self._reset_envs(self.reset_buf)
        if self.domain_rand:
            k_rand.observation_noise(self.dr_params, self.dr_rng, self.obs_policy)

    def _end_effectors(self, ee_vel_out) -> None:
        d = self.data
        k_kin.end_effectors(
            d.qpos,
            d.site_xpos,
            d.subtree_com,
            d.cvel,
            self.ee_site_ids,
            self.ee_site_body,
            self.root_body,
            self.ee_pos_h,
            self.ee_pos_w,
            ee_vel_out,
        )

    def _reset_envs(self, mask) -> None:
        """Reset the envs in ``mask`` (new state, goal, bookkeeping), then rebuild observations."""
        d = self.data
        k_reset.reset_envs(
            self.reset_params,
            mask,
            self.default_qpos,
            self.joint_lower,
            self.joint_upper,
            self.qpos_adr,
            self.dof_adr,
            self.ref_qpos,
            self.ref_qvel,
            self.rng_state,
            d.qpos,
            d.qvel,
            d.qacc_warmstart,
            d.ctrl,
            d.time,
            self.action,
            self.last_action,
            self.episode_length,
            self.episode_sums,
            self.last_episode_length,
            self.last_episode_sums,
        )
        if not self.domain_rand:
            k_rand.zero_rows(mask, self.last_last_action)
        else:  # also clears last_last_action
            k_rand.resample_episode(
                self.dr_params,
                mask,
                self.dr_rng,
                self.kp_scale,
                self.kd_scale,
                self.motor_strength,
                self.latency,
                self.action_hist,
                self.last_last_action,
                self.push_left,
            )
        k_cmd.update_commands(
            self.command_params,
            self.hand_targets,
            self.hand_fraction,
            mask,
            self.rng_state,
            self.command_timer,
            self.command,
        )
        # Reset envs have new positions: recompute kinematics before the observations read the end
        # effectors (the observation kernel derives the base terms from qpos/qvel itself). cvel is
        # stale for reset envs, so the velocities go to a scratch buffer.
        mjw.kinematics(self.model, d)
        # Put each reset env's lowest geom point at the ground clearance: the root moves vertically
        # and the kernel shifts the positions kinematics just wrote (cheaper than a second call).
        k_ground.lift_to_ground(
            self.ground_params,
            mask,
            d.qpos,
            d.geom_xpos,
            d.geom_xmat,
            d.xpos,
            d.xipos,
            d.xanchor,
            d.site_xpos,
            d.subtree_com,
            self.reset_lift,
        )
        self._end_effectors(self._ee_vel_scratch)
        self._observations()

    def _observations(self) -> None:
        d = self.data
        k_obs.compute_observations(
            self.obs_params,
            d.qpos,
            d.qvel,
            self.qpos_adr,
            self.dof_adr,
            self.default_q,
            self.last_action,
            self.command,
            self.ee_pos_h,
            self.obs_policy,
            self.obs_critic,
        )

    def set_command(self, command: torch.Tensor) -> dict[str, torch.Tensor]:
        """Set every env's goal and rebuild the observations with it, so that the next :meth:`step`'s
        policy input already holds this goal (the evaluation schedule; no one-step command lag). With
        domain randomisation on, the rebuilt policy observation gets its noise again (a fresh draw, as
        :meth:`step` gives it).

        Args:
            command: Shape (num_envs, 9): vx*, vy* [m/s] heading frame, yaw rate* [rad/s], left and
                right hand targets [m] (pelvis-relative, heading frame); on this env's torch device.

        Returns:
            The observation views (``{"policy", "critic"}``), rebuilt.
        """
        if tuple(command.shape) != (self.num_envs, k_cmd.COMMAND_DIM):
            raise ValueError(f"command: shape {tuple(command.shape)}, expected ({self.num_envs}, {k_cmd.COMMAND_DIM})")
        self._command_t.copy_(command)
        with wp.ScopedDevice(self.device):
            self._observations()
            if self.domain_rand:
                k_rand.observation_noise(self.dr_params, self.dr_rng, self.obs_policy)
        return self.obs

    def capture(self) -> None:
        """Record :meth:`simulate` in a graph (CUDA graph on the GPU, Warp's CPU graph on the CPU)."""
        with wp.ScopedDevice(self.device):
            with wp.ScopedCapture(device=self.device) as cap:
                self.simulate()
        self._graph = cap.graph

    def step(self, action: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advance every env by one policy step (``decimation`` physics steps).

        Args:
            action: Shape (num_envs, num_actions), on this env's torch device; any float dtype.

        Returns:
            ``(obs, reward, terminated, time_out)``: ``obs`` = ``{"policy": (num_envs, 72),
            "critic": (num_envs, 88)}``, ``reward`` (num_envs,), ``terminated`` (num_envs,) bool
            (fall or non-finite state), ``time_out`` (num_envs,) bool. Envs with either flag have
            already been reset; their observation is the first of the new episode. The tensors are
            views of persistent buffers, overwritten by the next step.
        """
        self._check_action(action)
        self._action_in_t.copy_(action)
        self._advance_curriculum()
        if self.use_graph and self._graph is None:
            self.capture()
        with wp.ScopedDevice(self.device):
            if self._graph is not None:
                wp.capture_launch(self._graph)
            else:
                self.simulate()
        return self.obs, self.reward_t, self.terminated_t, self.time_out_t

    def _hand_fraction_at(self, step: int) -> float:
        c = self.cfg.commands
        return k_cmd.hand_fraction_schedule(step, c.hand_curriculum_start, c.hand_curriculum_steps)

    def _advance_curriculum(self) -> None:
        """Count a policy step; every ``hand_curriculum_interval`` steps write the hand-target fraction
        to its device array (a fill on the env's stream before the step: no host sync)."""
        self._curriculum_step += 1
        if self._curriculum_step % self.cfg.commands.hand_curriculum_interval == 0:
            f = self._hand_fraction_at(self._curriculum_step)
            if f != self._hand_fraction_value:
                self._hand_fraction_value = f
                self.hand_fraction.fill_(f)

    @property
    def curriculum_step(self) -> int:
        """Policy steps counted by the curriculum (set it to resume a run; the fraction follows)."""
        return self._curriculum_step

    @curriculum_step.setter
    def curriculum_step(self, step: int) -> None:
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"curriculum_step must be an integer >= 0, got {step!r}")
        self._curriculum_step = int(step)
        interval = self.cfg.commands.hand_curriculum_interval
        self._hand_fraction_value = self._hand_fraction_at(self._curriculum_step // interval * interval)
        self.hand_fraction.fill_(self._hand_fraction_value)

    @property
    def hand_target_fraction(self) -> float:
        """Fraction of the (sorted) hand-target set that new goals are drawn from now."""
        return self._hand_fraction_value

    def _check_action(self, action) -> None:
        if not isinstance(action, torch.Tensor):
            raise ValueError(f"action must be a torch.Tensor, got {type(action).__name__}")
        shape = (self.num_envs, self.layout.num_actions)
        if tuple(action.shape) != shape:
            raise ValueError(f"action has shape {tuple(action.shape)}, expected {shape} (num_envs, num_actions)")
        if action.device != self.torch_device:
            raise ValueError(f"action is on {action.device}, the env on {self.torch_device}")
        if not action.is_floating_point():
            raise ValueError(f"action must be a floating-point tensor, got {action.dtype}")
        if self.cfg.control.nonfinite_action == "error" and not bool(torch.isfinite(action).all()):
            bad = (~torch.isfinite(action)).any(dim=1).nonzero().flatten()[:8].tolist()
            raise ValueError(f"non-finite action entries in envs {bad}")

    def reset(self, seed: int | None = None) -> dict[str, torch.Tensor]:
        """Reset every env (new initial states and goals); returns the observations.

        Args:
            seed: Re-seed every env's random stream first (as at construction with ``cfg.seed = seed``),
                so that the same seed gives the same initial states (periodic evaluation).
        """
        with wp.ScopedDevice(self.device):
            if seed is not None:
                k_reset.seed_rng(int(seed), self.rng_state)
            self._reset_envs(self._all_envs)
        return self.obs

    # ------------------------------------------------------------------------------------------
    # Views and logs

    @property
    def max_episode_length(self) -> int:
        return self.cfg.max_episode_length

    @property
    def qpos(self) -> torch.Tensor:
        """MuJoCo qpos of every env. Shape: (num_envs, 26)."""
        return wp.to_torch(self.data.qpos)

    @property
    def qvel(self) -> torch.Tensor:
        """MuJoCo qvel of every env (root angular velocity in the body frame). Shape: (num_envs, 25)."""
        return wp.to_torch(self.data.qvel)

    # ------------------------------------------------------------------------------------------
    # State (exact resume)

    _DATA_STATE = ("qpos", "qvel", "qacc_warmstart", "ctrl", "act", "time")
    """MuJoCo Warp ``Data`` fields that carry over from one step to the next."""
    _ENV_STATE = (
        "action",
        "last_action",
        "nonfinite_action_count",
        "nonfinite_state_count",
        "fall_count",
        "episode_length",
        "last_episode_length",
        "episode_sums",
        "last_episode_sums",
        "command",
        "command_timer",
        "rng_state",
        "feet_air_time",
        "feet_contact_time",
        "obs_policy",
        "obs_critic",
    )
    """Env buffers that carry over (the observations too: they are what the policy acts on next)."""
    _ENV_STATE_OPTIONAL = ("last_last_action",)
    _DR_STATE = (
        "dr_rng",
        "action_hist",
        "kp_scale",
        "kd_scale",
        "motor_strength",
        "latency",
        "push_timer",
        "push_left",
        "push_vec",
    )
    """Carried over as well when present in a state (older states lack them: zeros / unchanged)."""

    def state_dict(self) -> dict:
        """Copies (NumPy, host) of everything the next step depends on, for an exact resume."""
        out = {f"data.{k}": getattr(self.data, k).numpy().copy() for k in self._DATA_STATE}
        out.update({f"env.{k}": getattr(self, k).numpy().copy() for k in self._ENV_STATE})
        extra = self._ENV_STATE_OPTIONAL + (self._DR_STATE if self.domain_rand else ())
        out.update({f"env.{k}": getattr(self, k).numpy().copy() for k in extra})
        out["curriculum_step"] = self.curriculum_step
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (same ``num_envs`` and config); ``ValueError`` naming a bad field."""
        want = [f"data.{k}" for k in self._DATA_STATE] + [f"env.{k}" for k in self._ENV_STATE]
        missing = [k for k in want if k not in state]
        if missing:
            raise ValueError(f"env state: missing fields {missing}")
        with wp.ScopedDevice(self.device):
            for key in want:
                holder, name = (self.data, key[5:]) if key.startswith("data.") else (self, key[4:])
                arr = getattr(holder, name)
                value = np.asarray(state[key])
                if value.shape != tuple(arr.shape):
                    raise ValueError(f"env state {key}: shape {value.shape}, this env has {tuple(arr.shape)}")
                arr.assign(value)
            extra = self._ENV_STATE_OPTIONAL + (self._DR_STATE if self.domain_rand else ())
            for name in extra:
                if f"env.{name}" not in state:
                    continue
                arr, value = getattr(self, name), np.asarray(state[f"env.{name}"])
                shape = tuple(arr.shape) + tuple(getattr(arr.dtype, "_shape_", ()))
                if value.shape != shape:
                    raise ValueError(f"env state env.{name}: shape {value.shape}, this env has {shape}")
                arr.assign(value)
        self.curriculum_step = int(state["curriculum_step"])

    def log_metrics(self) -> dict[str, float]:
        """Scalars for the training logs of the step just taken (host sync).

        Per-term reward means (per step), goal-tracking errors, episode statistics of the envs that
        ended in this step, and cumulative counters (falls, non-finite states and actions).
        """
        t = wp.to_torch
        out: dict[str, float] = {}
        terms = t(self.reward_terms).mean(dim=0).tolist()
        for name, v in zip(self.layout.reward_terms, terms, strict=True):
            out[f"Reward/{name}"] = v
        err = t(self.errors).mean(dim=0).tolist()
        out["Metrics/lin_vel_error"], out["Metrics/yaw_rate_error"], out["Metrics/hand_pos_error"] = err
        out["Metrics/motion_prior"] = float(t(self.prior_phi).mean())
        # |a_t - a_{t-1}| (L2 over the joints, the strict eval's action_rate) of the envs not reset
        # this step (a reset clears both); during training it includes the exploration noise.
        live = ~self.reset_t
        if bool(live.any()):
            rate = torch.linalg.norm(t(self.last_action) - t(self.last_last_action), dim=1)
            out["Metrics/action_rate"] = float(rate[live].mean())
        done = self.reset_t
        n_done = int(done.sum())
        if n_done:
            out["Episode/length_s"] = float(t(self.last_episode_length)[done].float().mean()) * self.cfg.policy_dt
            sums = t(self.last_episode_sums)[done].mean(dim=0).tolist()
            for name, v in zip(self.layout.reward_terms, sums, strict=True):
                out[f"Episode_Reward/{name}"] = v
            out["Episode/fall_fraction"] = float(self.terminated_t[done].float().mean())
        out["Sim/solver_iterations_max"] = float(t(self.data.solver_niter).max())
        out["Env/falls"] = float(t(self.fall_count).sum())
        out["Env/nonfinite_states"] = float(t(self.nonfinite_state_count).sum())
        out["Env/nonfinite_actions"] = float(t(self.nonfinite_action_count).sum())
        out["Curriculum/hand_target_fraction"] = self._hand_fraction_value
        if self.domain_rand:
            m = self.model
            out["DR/friction_mean"] = float(t(m.geom_friction)[:, self.floor_geom, 0].mean())
            out["DR/robot_mass_mean_kg"] = float(t(m.body_mass).sum(dim=1).mean())
            out["DR/kp_scale_mean"] = float(t(self.kp_scale).mean())
            out["DR/motor_strength_mean"] = float(t(self.motor_strength).mean())
            out["DR/latency_steps_mean"] = float(t(self.latency).float().mean())
            force = t(self.data.xfrc_applied)[:, self.root_body, :3]
            out["DR/push_active_fraction"] = float((force.norm(dim=1) > 0).float().mean())
        return out


def _check_prior_reference(cfg: EnvCfg, motion_lib) -> None:
    """Refuse a library prior without a library; log what the prior compares with."""
    ref, weight = cfg.prior.reference, cfg.rewards.prior.weight
    if ref == "library" and motion_lib is None and weight > 0:
        raise ValueError(
            f"prior.reference is 'library' and rewards.prior.weight = {weight} > 0, but no motion library was "
            "given: pass motion_lib=..., or set prior.reference = 'standing_pose' (or rewards.prior.weight = 0)"
        )
    if weight == 0:
        log.info("motion prior: off (rewards.prior.weight = 0)")
    elif ref == "standing_pose":
        log.info("motion prior: the standing pose (prior.reference = 'standing_pose'), weight %g", weight)
    else:
        log.info("motion prior: %d motion-library frames, weight %g", motion_lib.num_frames, weight)


def _standing_ee_heading(mjm) -> np.ndarray:
    """End-effector positions relative to the pelvis (heading frame) in the standing keyframe. Shape: (1, 4, 3)."""
    d = mujoco.MjData(mjm)
    mujoco.mj_resetDataKeyframe(mjm, d, mjm.key("stand").id)
    mujoco.mj_kinematics(mjm, d)
    p = np.stack([d.site(n).xpos for n in robot_mod.END_EFFECTOR_SITES])
    return (p - d.qpos[:3])[None]  # identity heading in the keyframe

"""imitation/pretrain.py + dagger.py + closed_loop.py + `warploco pretrain`: reference pairs made by the
env's observation kernel, eq. 1 learning, DAgger relabelling, the checkpoint, and bad libraries."""

import json

import numpy as np
import pytest
import torch
from test_rl_init import small_library

from warploco import cli, robot
from warploco import rotations as rot
from warploco.config import EnvCfg
from warploco.imitation import dagger as D
from warploco.imitation import pretrain as P
from warploco.imitation.fk_torch import TorchFk
from warploco.imitation.motion_lib import MotionLibrary
from warploco.kernels import commands as k_cmd
from warploco.kernels import observations as k_obs


@pytest.fixture(scope="module")
def lib():
    return small_library(n=20)


@pytest.fixture(scope="module")
def lab():
    return P.Labeller.make(EnvCfg())


@pytest.fixture(scope="module")
def lib_path(lib, tmp_path_factory):
    return lib.save(tmp_path_factory.mktemp("pre") / "lib.npz")


def test_goals_and_last_action():
    lib = small_library()
    frames = np.array([0, 10, 59, 60, 119])  # clip starts, a middle frame, a clip's last frame
    g = P.reference_goals(lib, frames, lookahead=5)
    assert g.shape == (5, k_cmd.COMMAND_DIM)
    # Clip 0 walks along world x with no turn: vx* = 0.3 m/s, vy* = 0, yaw* = 0.
    np.testing.assert_allclose(g[:2, :3], [[0.3, 0, 0], [0.3, 0, 0]], atol=1e-6)
    # Hands: the pelvis-relative heading-frame hands of frame t + 5 (clamped at the clip's end).
    hands = lib.hand_targets()
    np.testing.assert_allclose(g[1, 3:6], hands[15, 0])
    np.testing.assert_allclose(g[2, 6:9], hands[59, 1])
    # Clip 1 turns at 0.3 rad/s while moving along world x: in the heading frame the velocity rotates.
    psi = 0.3 * 10 / 50.0
    g1 = P.reference_goals(lib, np.array([70]), lookahead=1)[0]
    v = lib.root_lin_vel[71]
    c, s = np.cos(psi), np.sin(psi)
    np.testing.assert_allclose(g1[:3], [c * v[0] + s * v[1], -s * v[0] + c * v[1], lib.root_ang_vel[71, 2]], atol=1e-6)
    a = P.reference_last_action(lib, frames, 0.25)
    np.testing.assert_allclose(a[1], (lib.q[9] - robot.H1.default_joint_pos) / 0.25)
    np.testing.assert_allclose(a[3], (lib.q[60] - robot.H1.default_joint_pos) / 0.25)  # clip start: own frame


def test_reference_states_in_the_env_give_the_dataset_observations(lib, lab):
    """The env, put in a reference state by ReferenceRollout, observes what the dataset holds (the last
    action aside: the dataset's is the dynamics label of frame t - 1), its end effectors are the
    library's, and a recorded step returns the states it acted in."""
    roll = D.ReferenceRollout(lib, 6, "cpu")
    frames = np.array([0, 5, 18, 20, 33, 45])
    roll.start(frames)
    s, labels = P.reference_samples(lib, [0, 1, 2], env_cfg=EnvCfg(), cfg=P.PretrainCfg(), labeller=lab)
    order = np.concatenate([np.arange(lib.clip_start[c], lib.clip_start[c] + lib.clip_length[c] - 1) for c in range(3)])
    rows = [int(np.nonzero(order == f)[0][0]) for f in frames]
    la = k_obs.POLICY_SLICES["last_action"]
    keep = np.r_[0 : la.start, la.stop : k_obs.POLICY_OBS_DIM]
    torch.testing.assert_close(roll.env.obs["policy"][:, keep], s.obs[rows][:, keep], rtol=0, atol=1e-5)
    # last action = label of the previous frame (a clip's first frame: its own)
    prev = [r if f in lib.clip_start else r - 1 for r, f in zip(rows, frames, strict=True)]
    want = (labels.lin.target[prev] - robot.H1.default_joint_pos) / 0.25
    np.testing.assert_allclose(s.obs[rows][:, la].numpy(), want, atol=1e-4)
    import warp as wp

    ee = wp.to_torch(roll.env.ee_pos_h).numpy()
    np.testing.assert_allclose(ee, lib.end_effectors_heading()[frames], atol=1e-4)
    torch.testing.assert_close(s.q_ref[rows], torch.as_tensor(lib.q[frames + 1], dtype=torch.float32))
    res = roll.run(D.actor_policy(P.build_actor()), 1, record=True)
    vis = res.samples()
    assert vis["obs"].shape == (6, k_obs.POLICY_OBS_DIM) and vis["frame"].tolist() == frames.tolist()
    np.testing.assert_allclose(vis["qpos"].numpy(), lib.qpos_qvel(frames)[0], atol=1e-5)


def family_library(n=20, clips=4, fps=50.0) -> MotionLibrary:
    """Clips of one motion family: the same joint pattern at other phases, speeds and turn rates."""
    q, pos, quat = [], [], []
    phase = np.random.default_rng(0).uniform(0, 2 * np.pi, robot.NUM_JOINTS)
    for c in range(clips):
        t = np.arange(n) / fps
        pos.append(np.stack([(0.3 + 0.2 * c) * t, 0 * t, np.full(n, robot.standing_height())], -1))
        quat.append(rot.axis_angle_to_quat(np.stack([0 * t, 0 * t, 0.2 * c * t], -1)))
        q.append(robot.H1.default_joint_pos + 0.2 * np.sin(2 * np.pi * 1.2 * t[:, None] + phase + 0.5 * c))
    return MotionLibrary.from_trajectories(
        fps=fps, clip_names=[f"c{c}" for c in range(clips)], clip_sources=[f"c{c}.npz" for c in range(clips)],
        clip_length=[n] * clips, q=np.concatenate(q), root_pos=np.concatenate(pos), root_quat=np.concatenate(quat),
    )  # fmt: skip


def test_pretraining_through_the_dynamics_beats_extrapolation_on_heldout_clips():
    """Eq. 1 on the MuJoCo next state, held-out clip (same motion family, another speed / turn / phase):
    the pretrained actor beats q_t + dt qd_t and every other parameter-free row; the root term has a
    gradient; DAgger adds corrective pairs. (Across unrelated motions, small_library's random phases per
    clip, the tiny actor does not generalise: that is measured on the real library, not asserted here.)"""
    lib = family_library()
    cfg = P.PretrainCfg(epochs=25, batch_size=64, holdout_clips=("c1",), noise_copies=1, relinearise_epochs=3)
    res = D.pretrain(lib, cfg, D.DaggerCfg(rounds=1, num_envs=2, horizon_s=0.1, epochs=1), progress=False)
    table = {r["predictor"]: r for r in res.loss_table}
    assert set(D.P.BASELINES) | {"expert", "actor (reference pairs)", "actor (+ corrective DAgger)"} == set(table)
    held = {k: v["heldout"]["total"] for k, v in table.items()}
    assert held["actor (reference pairs)"] < held["extrapolate"], held
    assert held["actor (reference pairs)"] < min(held[b] for b in D.P.BASELINES), held
    ref = [h for h in res.log.history if h["stage"] == "reference"]
    assert ref[-1]["train"]["total"] < 0.8 * ref[0]["train"]["total"]  # from the extrapolate start
    assert [h["expansion"] for h in ref][-1] == cfg.relinearise_rounds
    assert table["actor (reference pairs)"]["train"]["total"] < 0.8 * table["extrapolate"]["train"]["total"]
    (rnd,) = res.rounds
    assert rnd["pairs_added"] > 0 and rnd["pairs_total"] == res.num_reference_pairs + rnd["pairs_added"]
    # The root term of eq. 1 moves the actor: its gradient is not zero.
    fk = TorchFk(device="cpu")
    data, _ = P.reference_samples(lib, [0], env_cfg=EnvCfg(), cfg=cfg, labeller=P.Labeller.make(EnvCfg()))
    actor = res.actor
    actor.zero_grad()
    _, terms = P.imitation_loss(actor, data, fk, cfg, 0.25)
    terms["r"].backward()
    g = sum(float(p.grad.abs().sum()) for p in actor.parameters() if p.grad is not None)
    assert g > 0.0


@pytest.fixture(scope="module")
def cmu_lib():
    """The two committed CMU BVH clips (real motion capture), retargeted on the CPU (a few seconds)."""
    from warploco.imitation import default_set, retarget

    return retarget.retarget_files(default_set.default_clip_files(), device="cpu", strict=True).library


def test_pretraining_beats_extrapolation_on_a_heldout_real_clip(cmu_lib):
    """Real motion on both sides: train on CMU 131_01 (start, walk, stop), hold out CMU 02_01 (a walk). The exact
    MuJoCo eq. 1 loss of the new pretraining (start as q_t + dt qd_t, eq. 1 through the step, relinearised)
    beats q_t + dt qd_t on the held-out clip; the previous recipe (random initialisation, lr 1e-3) with the
    same budget does not. The 18-clip numbers: experiments/results/issue17_heldout_cpu.json."""
    import dataclasses

    from warploco.rl.config import PolicyCfg

    env_cfg = EnvCfg()
    cfg = P.PretrainCfg(epochs=10, relinearise_epochs=5, holdout_clips=("cmu_02_01_walk",), log_every=100)
    pc = PolicyCfg(actor_hidden_dims=(64, 64))
    labelled = D.label_library(cmu_lib, cfg, env_cfg=env_cfg)
    assert labelled.heldout_clips == [cmu_lib.clip_names.index("cmu_02_01_walk")]
    res = D.pretrain(cmu_lib, cfg, D.DaggerCfg(), env_cfg=env_cfg, policy_cfg=pc, progress=False, labelled=labelled)
    table = {r["predictor"]: r for r in res.loss_table}
    held = {k: v["heldout"]["total"] for k, v in table.items()}
    assert held["actor (reference pairs)"] < held["extrapolate"], held
    assert held["actor (reference pairs)"] < min(held[b] for b in ("zero_action", "copy", "extrapolate")), held
    assert table["actor (reference pairs)"]["train"]["total"] < 0.8 * table["extrapolate"]["train"]["total"]
    old = dataclasses.replace(cfg, init="random", learning_rate=1e-3, lr_schedule="constant", relinearise_rounds=0,
                              anchor_decay=0.0)  # fmt: skip
    res0 = D.pretrain(cmu_lib, old, D.DaggerCfg(), env_cfg=env_cfg, policy_cfg=pc, progress=False, labelled=labelled)
    held0 = {r["predictor"]: r["heldout"]["total"] for r in res0.loss_table}
    assert held0["actor (reference pairs)"] > held["extrapolate"], held0


def test_extrapolate_initialisation_is_exact_and_stays_an_rsl_rl_actor(tmp_path):
    """init_extrapolate makes the MLPModel output q* = q_t + dt qd_t for any state (far outside the
    normaliser's data too), and the checkpoint loads into the same network (``warploco train --init``)."""
    env_cfg = EnvCfg()
    actor = P.build_actor()
    g = torch.Generator().manual_seed(0)
    P.set_normalizer(actor, torch.randn(64, k_obs.POLICY_OBS_DIM, generator=g) * 0.1, 0.05)
    P.initialise(actor, P.PretrainCfg(), env_cfg)
    obs = torch.randn(256, k_obs.POLICY_OBS_DIM, generator=g) * 3.0  # 30 normaliser stds
    jp, jv = k_obs.POLICY_SLICES["joint_pos"], k_obs.POLICY_SLICES["joint_vel"]
    obs[:, jp] = torch.rand(256, 19, generator=g) * 3.0 - 1.5  # +-1.5 rad from the default pose
    obs[:, jv] = torch.rand(256, 19, generator=g) - 0.5  # +-10 rad/s (x 0.05)
    oc = env_cfg.observations
    want = (obs[:, jp] / oc.joint_pos_scale + env_cfg.policy_dt * obs[:, jv] / oc.joint_vel_scale) / 0.25
    with torch.no_grad():
        torch.testing.assert_close(P.act(actor, obs), want, rtol=0, atol=1e-4)
    path = P.save_actor(tmp_path / "a.pt", actor, policy_cfg=D.PolicyCfg(), env_cfg=env_cfg, meta={})
    with torch.no_grad():
        torch.testing.assert_close(P.act(P.actor_from_checkpoint(P.load_actor_checkpoint(path)), obs), want,
                                   rtol=0, atol=1e-4)  # fmt: skip
    with pytest.raises(ValueError, match="init: expected one of"):
        P.initialise(actor, P.PretrainCfg(init="copy"), env_cfg)


def test_max_pairs_per_clip_keeps_each_clips_first_pairs(lib, lab):
    full, _ = P.reference_samples(lib, [0, 1], env_cfg=EnvCfg(), cfg=P.PretrainCfg(), labeller=lab)
    cut, _ = P.reference_samples(lib, [0, 1], env_cfg=EnvCfg(), cfg=P.PretrainCfg(max_pairs_per_clip=5), labeller=lab)
    want = np.concatenate([np.arange(lib.clip_start[c], lib.clip_start[c] + 5) for c in (0, 1)])
    np.testing.assert_array_equal(cut.frame.numpy(), want)
    keep = np.isin(full.frame.numpy(), want)
    torch.testing.assert_close(cut.obs, full.obs[torch.as_tensor(keep)])  # the same pairs, last actions included
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_pairs_per_clip"):
            P.reference_samples(lib, [0], env_cfg=EnvCfg(), cfg=P.PretrainCfg(max_pairs_per_clip=bad), labeller=lab)


def test_relinearise_makes_the_linear_step_exact_at_the_actor(lib, lab):
    """After relinearise the linearised eq. 1 at the actor's targets equals the exact MuJoCo eq. 1 (before,
    the expansion was at the dynamics label and the two differ)."""
    cfg = P.PretrainCfg()
    s, _ = P.reference_samples(lib, [0], env_cfg=EnvCfg(), cfg=cfg, labeller=lab)
    actor = P.build_actor()
    P.set_normalizer(actor, s.obs, cfg.normalizer_min_std)
    P.initialise(actor, cfg, EnvCfg())
    fk = TorchFk(device="cpu")
    exact = P.exact_loss(s, P.actor_targets(actor, s, 0.25), lab, cfg)["total"]
    before = P.evaluate(actor, s, fk, cfg, 0.25)["total"]
    after = P.evaluate(actor, P.relinearise(actor, s, lab, 0.25), fk, cfg, 0.25)["total"]
    assert after == pytest.approx(exact, rel=1e-3)
    assert abs(before - exact) > 10 * abs(after - exact)


def test_dagger_keeps_only_visited_states_near_the_reference(lib, lab):
    """label_visited with max_joint_err drops a state that drifted 0.2 rad RMS from its reference frame."""
    frames = np.array([3, 4, 5])
    qpos, qvel = lib.qpos_qvel(frames)
    qpos[1, 7:] += 0.2
    obs = torch.zeros(3, k_obs.POLICY_OBS_DIM)
    visited = {"obs": obs, "qpos": torch.as_tensor(qpos, dtype=torch.float32),
               "qvel": torch.as_tensor(qvel, dtype=torch.float32), "frame": torch.as_tensor(frames)}  # fmt: skip
    rng = np.random.default_rng(0)
    cfg = P.PretrainCfg()
    kept = D.label_visited(lib, visited, lab, cfg, device="cpu", max_pairs=10, rng=rng, max_joint_err=0.05)
    assert kept.frame.tolist() == [3, 5]
    every = D.label_visited(lib, visited, lab, cfg, device="cpu", max_pairs=10, rng=rng, max_joint_err=None)
    assert every.frame.tolist() == [3, 4, 5]


def test_checkpoint_round_trip(tmp_path):
    actor = P.build_actor()
    obs = torch.randn(16, k_obs.POLICY_OBS_DIM, generator=torch.Generator().manual_seed(0))
    P.set_normalizer(actor, obs, 0.05)
    path = P.save_actor(tmp_path / "a.pt", actor, policy_cfg=D.PolicyCfg(), env_cfg=EnvCfg(), meta={"x": 1})
    ckpt = P.load_actor_checkpoint(path)
    assert ckpt["obs_layout"]["policy_obs_dim"] == k_obs.POLICY_OBS_DIM
    assert ckpt["obs_layout"]["policy_slices"]["command"] == [63, 72]
    assert ckpt["joint_names"] == list(robot.JOINT_NAMES) and ckpt["meta"] == {"x": 1}
    assert float(ckpt["obs_normalizer"]["_std"].min()) >= 0.05
    with torch.no_grad():
        torch.testing.assert_close(P.act(P.actor_from_checkpoint(ckpt), obs), P.act(actor, obs))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.pt: field '<file>'"):
        P.load_actor_checkpoint(tmp_path / "junk.pt")


def test_layering_actor_below_both_stages():
    """warploco.actor imports neither stage; imitation.pretrain does not import rl.init / rl.checkpoint."""
    import subprocess
    import sys

    code = (
        "import sys; import warploco.actor; "
        "assert not any(m.startswith('warploco.imitation') for m in sys.modules), 'actor imports imitation'; "
        "assert 'warploco.rl.init' not in sys.modules and 'warploco.rl.checkpoint' not in sys.modules; "
        "import warploco.imitation.pretrain; "
        "assert 'warploco.rl.init' not in sys.modules and 'warploco.rl.checkpoint' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _rewrite(src, dst, **changes):
    with np.load(src) as d:
        fields = {k: d[k] for k in d.files}
    fields.update(changes)
    np.savez(dst, **fields)
    return dst


def test_bad_libraries_are_refused(lib_path, tmp_path):
    with np.load(lib_path) as d:
        names, q = d["joint_names"], d["q"]
    swapped = names.copy()
    swapped[[3, 4]] = swapped[[4, 3]]
    nan_q = q.copy()
    nan_q[7, 2] = np.nan
    cases = [
        ("version", {"format_version": np.int64(99)}, "format_version"),
        ("order", {"joint_names": swapped}, r"joint_names': joint order differs .* column 3"),
        ("count", {"joint_names": names[:18], "q": q[:, :18], "qd": q[:, :18]}, r"18 joints, the robot has 19"),
        ("nan", {"q": nan_q}, r"field 'q': contains NaN"),
    ]  # fmt: skip
    for tag, change, match in cases:
        p = _rewrite(lib_path, tmp_path / f"{tag}.npz", **change)
        with pytest.raises(ValueError, match=match) as exc:
            P.load_library(p)
        assert str(p) in str(exc.value)
        with pytest.raises(SystemExit) as ex:
            cli.main(["pretrain", "--motions", str(p), "--out", str(tmp_path / f"{tag}.pt"), "--device", "cpu"])
        assert ex.value.code == 2 and not (tmp_path / f"{tag}.pt").exists()
    fps = _rewrite(lib_path, tmp_path / "fps.npz", fps=np.float64(30.0))
    with pytest.raises(ValueError, match=r"field 'fps': 30.0 Hz, expected the policy rate 50 Hz"):
        P.load_library(fps)


def test_cli_pretrain_writes_actor_report_and_table(lib_path, tmp_path, capsys):
    out = tmp_path / "run" / "actor.pt"
    args = ["pretrain", "--motions", str(lib_path), "--out", str(out), "--device", "cpu", "--epochs", "2",
            "--holdout", "c2", "--dagger", "1", "--dagger-envs", "2", "--dagger-epochs", "1", "--dagger-horizon", "0.1",
            "--closed-loop-envs", "2", "--closed-loop-horizon", "0.1", "--no-progress"]  # fmt: skip
    cli.main(args)
    printed = capsys.readouterr().out
    assert "heldout total" in printed and "extrapolate" in printed and "actor (+ corrective DAgger)" in printed
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["heldout_clips"] == ["c2"]
    rows = report["closed_loop"]
    assert [r["policy"] for r in rows] == ["zero_action", "replay", "extrapolate", "actor (reference pairs)",
                                          "actor (+ corrective DAgger)"]  # fmt: skip
    assert P.load_actor_checkpoint(out)["meta"]["dagger_rounds"][0]["round"] == 1
    assert P.load_actor_checkpoint(out.with_name("actor_reference.pt"))
    assert {r["predictor"] for r in report["loss_table"]} >= {"zero_action", "copy", "extrapolate", "replay"}
    assert not list(out.parent.glob("*.tmp"))

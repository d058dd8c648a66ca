"""imitation/closed_loop.py + `warploco track`: survival and tracking errors over all steps with the
fallen state held, the parameter-free rows, clip kinds, both engines, and the JSON table."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from test_rl_init import small_library

from warploco import cli
from warploco.config import EnvCfg
from warploco.imitation import closed_loop as CL
from warploco.imitation import dagger as D
from warploco.imitation import pretrain as P


@pytest.fixture(scope="module")
def lib():
    return small_library(n=40, clips=2)


def test_a_fall_is_held_until_the_end_of_the_horizon(lib):
    roll = D.ReferenceRollout(lib, 3, "cpu")
    roll.start(np.array([0, 1, 40]))
    res = roll.run(lambda obs: torch.full((obs.shape[0], 19), 10.0), 35)  # every joint to its limit: falls
    assert bool(res.fell.all()) and int(res.episode_steps.max()) < 35
    for i in range(3):
        k = int(res.episode_steps[i])
        after = res.joint_err[k - 1 :, i]
        assert torch.isfinite(after).all() and torch.allclose(after, after[0].expand_as(after))
        # the mean over all steps counts the fallen state: larger than over the living steps only
        assert float(res.joint_err[:, i].mean()) > float(res.joint_err[: k - 1, i].mean())
    # horizon: no further than the clip's last frame (frame 1 of a 40-frame clip: 38 steps left)
    assert res.horizon_steps.tolist() == [35, 35, 35]
    roll.start(np.array([30, 35, 70]))
    res = roll.run(CL.zero_policy, 35)
    assert res.horizon_steps.tolist() == [9, 4, 9]
    assert torch.isnan(res.joint_err[10:]).all() and torch.isfinite(res.joint_err[:4]).all()


def test_rows_kinds_and_engines(lib):
    actor = P.build_actor()
    cfg = CL.ClosedLoopCfg(num_envs=2, horizon_s=0.2)
    warp = CL.measure(lib, {"actor": actor}, cfg)
    assert [r["policy"] for r in warp] == ["zero_action", "replay", "extrapolate", "actor"]
    assert {r["kind"] for r in warp} == {"amass"}  # small_library's clips are .npz sources
    keys = {"survival_mean_s", "survival_median_s", "finished_frac", "joint_err", "ee_err", "root_err", "kind"}
    assert all(keys <= set(r) for r in warp)
    mj = CL.measure(lib, {"actor": actor}, cfg, engine="mujoco")
    for a, b in zip(warp, mj, strict=True):  # same model and PD: the engines agree closely over 0.2 s
        assert abs(a["joint_err"] - b["joint_err"]) < 5e-3 and a["finished_frac"] == b["finished_frac"]
    with pytest.raises(ValueError, match="--engine 'bullet'"):
        CL.measure(lib, {}, cfg, engine="bullet")


def test_clip_kinds():
    lib = small_library(n=10, clips=3)
    lib = dataclasses.replace(lib, clip_sources=("cmu/02_01.bvh", "amass/x.npz", "Synthetic/walk.npz"),
                              clip_formats=("bvh", "smplh", "smplh"))  # fmt: skip
    assert [CL.clip_kind(lib, c) for c in range(3)] == ["cmu_bvh", "amass", "synthetic"]


def test_cli_track_writes_the_table(lib, tmp_path, capsys):
    path = P.save_actor(tmp_path / "actor.pt", P.build_actor(), policy_cfg=D.PolicyCfg(), env_cfg=EnvCfg(), meta={})
    lp = lib.save(tmp_path / "lib.npz")
    out = tmp_path / "table.json"
    cli.main(["track", "--actor", str(path), "--motions", str(lp), "--num-envs", "2", "--horizon", "0.1",
              "--device", "cpu", "--out", str(out)])  # fmt: skip
    rep = json.loads(out.read_text())
    assert [r["policy"] for r in rep["rows"]] == ["zero_action", "replay", "extrapolate", "actor"]
    printed = capsys.readouterr().out
    assert "surv mean [s]" in printed and "extrapolate" in printed
    (tmp_path / "junk.pt").write_bytes(b"x")
    with pytest.raises(SystemExit) as ex:
        cli.main(
            ["track", "--actor", str(tmp_path / "junk.pt"), "--motions", str(lp), "--out", str(tmp_path / "t2.json")]
        )
    assert ex.value.code == 2 and not (tmp_path / "t2.json").exists()
    one = tmp_path / "one.json"  # --clips: only the named clips are measured; an unknown name is refused
    cli.main(["track", "--actor", str(path), "--motions", str(lp), "--num-envs", "2", "--horizon", "0.1",
              "--device", "cpu", "--engine", "mujoco", "--clips", lib.clip_names[1], "--out", str(one)])  # fmt: skip
    rows = json.loads(one.read_text())["rows"]
    assert len(rows) == 4 and all(r["clips"] == [lib.clip_names[1]] for r in rows)
    with pytest.raises(SystemExit) as ex:
        cli.main(["track", "--actor", str(path), "--motions", str(lp), "--clips", "no_such_clip", "--out",
                  str(tmp_path / "t3.json")])  # fmt: skip
    assert ex.value.code == 2 and not (tmp_path / "t3.json").exists()


def test_mujoco_rollout_restarts_some_envs(lib):
    """``MjReferenceRollout.start(frames, envs=...)`` resets only the listed envs to their reference states."""
    roll = CL.MjReferenceRollout(lib, 3)
    first = np.array([0, 1, 2])
    roll.start(first)
    roll.qpos += 0.01  # as if the envs had moved
    moved = roll.qpos.copy()
    roll.start(np.array([5]), envs=np.array([1]))
    qpos, _ = lib.qpos_qvel(np.array([5]))
    assert np.array_equal(roll.qpos[1], qpos[0]) and roll._frame.tolist() == [0, 5, 2]
    assert np.array_equal(roll.qpos[[0, 2]], moved[[0, 2]])
    assert first.tolist() == [0, 1, 2]  # the caller's frames are not written through


def test_start_noise_makes_envs_on_one_start_frame_distinct_trials(lib):
    """A clip shorter than the horizon has one start frame: without start noise every env of a deterministic
    engine repeats one trajectory; the seeded joint offset (clamped to the joint ranges, the same for every row)
    makes them distinct trials, and the table says how many start frames it had."""
    from warploco import robot

    roll = CL.MjReferenceRollout(lib, 3)
    frames = np.zeros(3, np.int64)
    roll.start(frames)
    same = roll.run(CL.zero_policy, 5).joint_err
    assert torch.allclose(same[:, 0], same[:, 1]) and torch.allclose(same[:, 0], same[:, 2])
    off = np.zeros((3, 19))
    off[1], off[2, 3] = 0.05, 10.0  # env 2: far past the knee's range, clamped
    roll.start(frames, joint_offset=off)
    rng = robot.H1.joint_array("range")
    assert np.allclose(roll.qpos[1, 7:], np.clip(lib.q[0] + 0.05, rng[:, 0], rng[:, 1]))
    assert roll.qpos[2, 7 + 3] == rng[3, 1]
    diff = roll.run(CL.zero_policy, 5).joint_err
    assert not torch.allclose(diff[:, 0], diff[:, 1])
    with pytest.raises(ValueError, match="joint_offset of shape"):
        roll.start(frames, joint_offset=np.zeros((2, 19)))
    cfg = CL.ClosedLoopCfg(num_envs=3, horizon_s=5.0, start_noise=0.0)  # longer than both clips: first frames
    rows = CL.measure(lib, {}, cfg, engine="mujoco")
    assert all(r["distinct_start_frames"] <= 2 and r["start_noise"] == 0.0 for r in rows)
    with pytest.raises(ValueError, match="start_noise"):
        CL.measure(lib, {}, dataclasses.replace(cfg, start_noise=-0.1), engine="mujoco")


def test_warp_rollout_restarts_some_envs(lib):
    """``ReferenceRollout.start(frames, envs=...)`` (MuJoCo Warp) resets only the listed envs, with their goal and
    observation, and leaves the others' state as it was; bad envs are refused."""
    roll = D.ReferenceRollout(lib, 3, "cpu")
    roll.start(np.array([0, 1, 2]))
    roll.run(CL.zero_policy, 3)
    moved_q, moved_v = roll.env.qpos.clone(), roll.env.qvel.clone()
    roll.start(np.array([45]), envs=np.array([1]))
    qpos, qvel = lib.qpos_qvel(np.array([45]))
    assert torch.allclose(roll.env.qpos[1].double(), torch.as_tensor(qpos[0]), atol=1e-6)
    assert torch.allclose(roll.env.qvel[1].double(), torch.as_tensor(qvel[0]), atol=1e-5)
    assert torch.equal(roll.env.qpos[[0, 2]], moved_q[[0, 2]]) and torch.equal(roll.env.qvel[[0, 2]], moved_v[[0, 2]])
    assert roll._frame.tolist() == [3, 45, 5] and roll._start.tolist() == [0, 45, 2]
    whole = D.ReferenceRollout(lib, 3, "cpu")  # the observation of env 1 is the one a whole start gives
    whole.start(np.array([3, 45, 5]))
    torch.testing.assert_close(roll.env.obs["policy"][1], whole.env.obs["policy"][1], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="distinct indices"):
        roll.start(np.array([4, 5]), envs=np.array([1, 1]))
    with pytest.raises(ValueError, match="expected 1 frames"):
        roll.start(np.array([4, 5]), envs=np.array([1]))


def test_tracking_env_engines_agree_and_actor_files_round_trip(lib, tmp_path):
    """``experiments/mpc_ppo.py``: the tracking env gives the same episodes in C MuJoCo and MuJoCo Warp (same
    starts, rewards within the engines' difference), restarts the envs whose clip ends, and an actor file becomes
    its student and back without changing an action."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import mpc_ppo as PPO

    cfg = EnvCfg()
    envs = {e: PPO.TrackingEnv(lib, [0, 1], 4, cfg, start_noise=0.02, seed=3, reference=False, engine=e,
                               min_remaining=10) for e in ("mujoco", "warp")}  # fmt: skip
    torch.testing.assert_close(envs["mujoco"].obs(), envs["warp"].obs(), atol=2e-4, rtol=0)
    for env in envs.values():  # near the clips' ends (frames 39, 79 are the last): truncations within 3 steps
        env.roll.start(np.array([36, 37, 76, 77]))
    lengths = {e: [] for e in envs}
    for _ in range(8):
        out = {e: env.step(torch.zeros(4, 19)) for e, env in envs.items()}
        m, w = out["mujoco"], out["warp"]
        assert torch.equal(m["fell"], w["fell"]) and torch.equal(m["truncated"], w["truncated"])
        assert float((m["reward"] - w["reward"]).abs().max()) < 0.02
        assert ((m["reward"] >= 0) & (m["reward"] <= 1)).all()
        for e in envs:
            lengths[e] += out[e]["lengths"].tolist()
    assert lengths["mujoco"] == lengths["warp"] and sorted(lengths["warp"][:4]) == [2, 2, 3, 3]
    with pytest.raises(ValueError, match="engine 'bullet'"):
        PPO.TrackingEnv(lib, [0], 2, cfg, start_noise=0.0, seed=0, engine="bullet")

    from warploco.actor import act, build_actor, load_actor, save_actor, set_normalizer
    from warploco.rl.config import PolicyCfg

    actor = build_actor()
    obs = envs["warp"].obs()
    set_normalizer(actor, obs + torch.randn(obs.shape, generator=torch.Generator().manual_seed(0)), min_std=0.05)
    path = save_actor(tmp_path / "a.pt", actor, policy_cfg=PolicyCfg(), env_cfg=cfg, meta={})
    student = PPO.student_from_actor(path)
    torch.testing.assert_close(student(obs), act(actor.eval(), obs), atol=1e-5, rtol=0)
    PPO.export_actor(student, path, tmp_path / "b.pt", obs, cfg, meta={})
    back, _ = load_actor(tmp_path / "b.pt")
    torch.testing.assert_close(act(back, obs), act(actor, obs), atol=1e-5, rtol=0)

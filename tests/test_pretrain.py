"""imitation/pretrain.py + dagger.py + closed_loop.py + `warploco pretrain`: reference pairs made by the
env's observation kernel, eq. 1 learning, DAgger relabelling, the checkpoint, and bad libraries."""

import json

import numpy as np
import pytest
import torch
from test_rl_init import small_library

from warploco import cli, robot
from warploco.config import EnvCfg
from warploco.imitation import closed_loop
from warploco.imitation import dagger as D
from warploco.imitation import pretrain as P
from warploco.kernels import commands as k_cmd
from warploco.kernels import observations as k_obs


@pytest.fixture(scope="module")
def lib():
    return small_library()


@pytest.fixture(scope="module")
def lib_path(lib, tmp_path_factory):
    return lib.save(tmp_path_factory.mktemp("pre") / "lib.npz")


def test_goals_and_last_action(lib):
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


def test_reference_states_in_the_env_give_the_dataset_observations(lib):
    """The env, put in a reference state by ReferenceRollout, observes exactly what the dataset holds,
    and its end effectors are the library's (pelvis-relative, heading frame)."""
    roll = D.ReferenceRollout(lib, 8, "cpu")
    frames = np.array([0, 5, 30, 58, 60, 75, 121, 150])
    roll.start(frames)
    s = P.reference_samples(lib, [0, 1, 2], env_cfg=EnvCfg(), goal_lookahead=5)
    order = np.concatenate([np.arange(lib.clip_start[c], lib.clip_start[c] + lib.clip_length[c] - 1) for c in range(3)])
    rows = [int(np.nonzero(order == f)[0][0]) for f in frames]
    torch.testing.assert_close(roll.env.obs["policy"], s.obs[rows], rtol=0, atol=1e-6)
    import warp as wp

    ee = wp.to_torch(roll.env.ee_pos_h).numpy()
    np.testing.assert_allclose(ee, lib.end_effectors_heading()[frames], atol=1e-4)
    torch.testing.assert_close(s.q_ref[rows], torch.as_tensor(lib.q[frames + 1], dtype=torch.float32))

    # One recorded step: the pairs are the start observations relabelled with frame f0 + 1, the FK
    # root the simulated (here: reference) tilt, zero tilt error at the start.
    res = roll.run(D.actor_policy(P.build_actor()), 1, record=True)
    pairs = res.samples()
    assert len(pairs) == 8
    torch.testing.assert_close(pairs.obs, s.obs[rows])
    torch.testing.assert_close(pairs.q_ref, s.q_ref[rows])
    torch.testing.assert_close(pairs.fk_quat, s.fk_quat[rows], atol=1e-3, rtol=0)  # tilt of f0 vs f0 + 1
    assert float(pairs.tilt_err_sq.max()) < 1e-10


def test_pretraining_lowers_the_loss_tenfold_and_dagger_adds_pairs(lib):
    cfg = P.PretrainCfg(epochs=25, holdout_clips=("c1",))
    res = D.pretrain(lib, cfg, D.DaggerCfg(rounds=1, num_envs=8, horizon_s=0.3, epochs=2), progress=False)
    hist = res.log.history
    ref = [h for h in hist if h["stage"] == "reference"]
    assert len(ref) == cfg.epochs + 1 and res.heldout_clips == ["c1"]
    assert ref[0]["train"]["total"] > 10 * ref[-1]["train"]["total"]
    assert ref[-1]["heldout"]["total"] < ref[0]["heldout"]["total"]
    assert set(ref[-1]["train"]) == {"total", "q", "e", "r"} and ref[-1]["train"]["r"] == 0.0
    (rnd,) = res.rounds
    assert rnd["pairs_added"] > 0 and rnd["pairs_total"] == res.num_reference_pairs + rnd["pairs_added"]
    assert any(h["stage"] == "dagger1" for h in hist)
    # The pre-DAgger copy is a different network from the final actor.
    obs = P.reference_samples(lib, [0], env_cfg=EnvCfg(), goal_lookahead=5).obs
    with torch.no_grad():
        assert not torch.equal(P.act(res.actor, obs), P.act(res.actor_reference, obs))


def test_checkpoint_round_trip(lib, tmp_path):
    actor = P.build_actor()
    obs = P.reference_samples(lib, [0], env_cfg=EnvCfg(), goal_lookahead=5).obs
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
    args = ["pretrain", "--motions", str(lib_path), "--out", str(out), "--device", "cpu", "--epochs", "3",
            "--holdout", "c2", "--dagger", "1", "--dagger-envs", "4", "--dagger-epochs", "1", "--dagger-horizon", "0.2",
            "--closed-loop-envs", "4", "--closed-loop-horizon", "0.3", "--no-progress"]  # fmt: skip
    cli.main(args)
    printed = capsys.readouterr().out
    assert "heldout total" in printed and "(c) zero action" in printed and "(b) pretrained + DAgger" in printed
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["heldout_clips"] == ["c2"] and len(report["closed_loop"]) == 4
    assert P.load_actor_checkpoint(out)["meta"]["dagger_rounds"][0]["round"] == 1
    assert P.load_actor_checkpoint(out.with_name("actor_reference.pt"))
    assert not list(out.parent.glob("*.tmp"))
    rows = report["closed_loop"]
    table = closed_loop.format_table(rows).splitlines()
    assert len(table) == 2 + 4 + 1 and table[-1].endswith("errors over the first 0.30 s)")

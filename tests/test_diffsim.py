"""imitation/diffsim.py: the policy step in C MuJoCo (against the MuJoCo Warp env), the linearised step's
gradient (gradcheck; against finite differences through the same MuJoCo step; the root term), the
dynamics labels / corrective expert, and bad input (NaN -> error naming clip and frame)."""

import numpy as np
import pytest
import torch
from test_rl_init import small_library

from warploco import robot
from warploco.config import EnvCfg
from warploco.imitation import dagger as D
from warploco.imitation import diffsim as DS
from warploco.imitation import pretrain as P
from warploco.imitation.fk_torch import TorchFk


@pytest.fixture(scope="module")
def lib():
    return small_library(n=30)


@pytest.fixture(scope="module")
def lab():
    return P.Labeller.make(EnvCfg())


def _refs(lib, frames):
    return lib.q[frames + 1], lib.end_effectors_heading()[frames + 1], lib.root_quat[frames + 1]


def test_mujoco_step_is_the_env_step(lib, lab):
    """PD as position actuators in C MuJoCo = the env's PD kernel + MuJoCo Warp, one policy step."""
    frames = np.array([3, 12, 33, 50])
    roll = D.ReferenceRollout(lib, len(frames), "cpu")
    roll.start(frames)
    action = torch.as_tensor(np.random.default_rng(0).normal(0, 0.5, (len(frames), 19)), dtype=torch.float32)
    roll.run(lambda obs: action, 1)
    qpos, qvel = lib.qpos_qvel(frames)
    qp, qv = lab.dyn.step(qpos, qvel, robot.H1.default_joint_pos + 0.25 * action.double().numpy())
    np.testing.assert_allclose(roll.env.qpos.numpy(), qp, atol=2e-4)
    np.testing.assert_allclose(roll.env.qvel.numpy(), qv, atol=2e-2)
    # The torque clamp is in the model: a huge target saturates at the motor limits.
    big = lab.dyn.step(qpos[:1], qvel[:1], qpos[:1, 7:] + 50.0)[0]
    bigger = lab.dyn.step(qpos[:1], qvel[:1], qpos[:1, 7:] + 500.0)[0]
    np.testing.assert_allclose(big, bigger, atol=1e-9)


def test_linear_step_gradcheck():
    """The torch bridge (linearised step + tilt + FK + eq. 1) in float64 against numerical gradients."""
    g = torch.Generator().manual_seed(0)
    n = 3
    lin = DS.StepTensors(
        target0=torch.randn(n, 19, generator=g, dtype=torch.float64) * 0.2,
        q_bar=torch.as_tensor(robot.H1.default_joint_pos).repeat(n, 1) + 0.1,
        root_bar=torch.nn.functional.normalize(torch.tensor([[1.0, 0.05, -0.03, 0.2]] * n, dtype=torch.float64), dim=1),
        jac=torch.randn(n, 22, 19, generator=g, dtype=torch.float64) * 0.3,
    )
    q_ref = lin.q_bar + 0.05
    ee_ref = torch.zeros(n, 4, 3, dtype=torch.float64)
    root_ref = torch.tensor([[1.0, 0.0, 0.0, 0.0]] * n, dtype=torch.float64)
    fk = TorchFk(device="cpu")

    def f(target):
        qn, rn = DS.linear_next_state(target, lin)
        return DS.total(DS.next_state_terms(qn, rn, q_ref, ee_ref, root_ref, fk), DS.Weights())

    x = (lin.target0 + 0.05 * torch.randn(n, 19, generator=g, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-6)


def test_gradient_matches_finite_differences_through_mujoco(lib, lab):
    """d(eq. 1 of the next state)/d(action) of the linearised step = central differences of the real
    MuJoCo step, for the total and for the root-orientation term alone (which is not zero)."""
    frames = np.array([5, 40])
    qpos, qvel = lib.qpos_qvel(frames)
    q_ref, ee_ref, root_ref = _refs(lib, frames)
    target = lib.q[frames + 1] + 0.05
    lin = DS.linearise(lab.dyn, qpos, qvel, target)
    st = P.Samples.from_numpy(torch.device("cpu"), obs=np.zeros((2, 72)), qpos=qpos, qvel=qvel, q_ref=q_ref,
                              ee_ref=ee_ref, root_ref=root_ref, target0=lin.target, q_bar=lin.q_next,
                              root_bar=lin.root_next, jac=lin.jac, clip=np.zeros(2), frame=frames).step()  # fmt: skip
    t = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
    x = t(target).requires_grad_(True)
    qn, rn = DS.linear_next_state(x, st)
    terms = DS.next_state_terms(qn, rn, t(q_ref), t(ee_ref), t(root_ref), lab.fk)
    g_r = torch.autograd.grad(terms["r"].sum(), x, retain_graph=True)[0].numpy()
    g_tot = torch.autograd.grad(DS.total(terms, DS.Weights()).sum(), x)[0].numpy()
    assert np.linalg.norm(g_r) > 1e-4  # the root term moves with the action (through contacts)
    eps = 2e-3
    fd_r, fd_tot = np.zeros_like(g_r), np.zeros_like(g_tot)
    for j in range(19):
        d = np.zeros(19)
        d[j] = eps
        tp = DS.exact_terms(lab.dyn, qpos, qvel, target + d, q_ref, ee_ref, root_ref, lab.fk)
        tm = DS.exact_terms(lab.dyn, qpos, qvel, target - d, q_ref, ee_ref, root_ref, lab.fk)
        fd_r[:, j] = (tp["r"] - tm["r"]) / (2 * eps)
        fd_tot[:, j] = (DS.total_np(tp, DS.Weights()) - DS.total_np(tm, DS.Weights())) / (2 * eps)
    for g, fd in ((g_tot, fd_tot), (g_r, fd_r)):
        rel = np.linalg.norm(g - fd) / np.linalg.norm(fd)
        assert rel < 0.1, (rel, g, fd)


def test_expert_is_corrective_and_beats_replay(lib, lab):
    """From drifted states the label differs from the reference frame and its MuJoCo next state is
    closer (eq. 1) to the reference's next state than PD to the reference frame or q + dt qd."""
    frames = np.array([4, 15, 36, 47])
    qpos, qvel = lib.qpos_qvel(frames)
    rng = np.random.default_rng(1)
    qpos[:, 7:] += rng.normal(0, 0.08, (4, 19))
    qvel[:, 6:] += rng.normal(0, 0.5, (4, 19))
    ex = P.label_states(lib, lab, frames, qpos, qvel, P.PretrainCfg())
    q_ref, ee_ref, root_ref = _refs(lib, frames)
    w = DS.Weights()
    loss = lambda tg: DS.total_np(DS.exact_terms(lab.dyn, qpos, qvel, tg, q_ref, ee_ref, root_ref, lab.fk), w)  # noqa: E731
    np.testing.assert_allclose(loss(ex.lin.target), ex.loss, rtol=1e-4, atol=1e-7)
    # One policy step cannot undo a 0.08 rad drift (PD gains, torque limits): better, not perfect.
    assert np.all(ex.loss <= loss(q_ref) + 1e-9) and ex.loss.mean() < 0.8 * loss(q_ref).mean()
    assert ex.loss.mean() < 0.8 * loss(qpos[:, 7:] + 0.02 * qvel[:, 6:]).mean()
    assert np.abs(ex.lin.target - q_ref).max() > 0.05
    assert ex.root_residual.shape == (4, 6) and np.all(np.isfinite(ex.root_residual))


def test_nan_in_the_step_names_clip_and_frame(lib, lab, monkeypatch):
    frames = np.array([2, 31, 40])
    qpos, qvel = lib.qpos_qvel(frames)
    bad = qvel.copy()
    bad[1, 8] = np.nan
    with pytest.raises(DS.NonFiniteStep, match=r"state qvel: non-finite result at clip 'c1' frame 1"):
        P.label_states(lib, lab, frames, qpos, bad, P.PretrainCfg())
    real = lab.dyn.step

    def unstable(qp, qv, tg):
        out = real(qp, qv, tg)
        out[0][2::3] = np.nan  # every third rollout blows up (the first call: frame 40 = clip c1, frame 10)
        return out

    monkeypatch.setattr(lab.dyn, "step", unstable)
    with pytest.raises(
        DS.NonFiniteStep, match=r"MuJoCo policy step: non-finite result at clip 'c1' frame 10 .*unstable"
    ):
        P.label_states(lib, lab, frames, qpos, qvel, P.PretrainCfg())


def test_library_without_the_dynamics_fields_is_refused(lib, tmp_path):
    from warploco import cli

    path = lib.save(tmp_path / "lib.npz")
    with np.load(path) as d:
        fields = {k: d[k] for k in d.files if k != "qd"}
    np.savez(tmp_path / "noqd.npz", **fields)
    with pytest.raises(ValueError, match=r"noqd\.npz: field 'qd': missing"):
        P.load_library(tmp_path / "noqd.npz")
    with pytest.raises(SystemExit) as ex:
        cli.main(
            ["pretrain", "--motions", str(tmp_path / "noqd.npz"), "--out", str(tmp_path / "a.pt"), "--device", "cpu"]
        )
    assert ex.value.code == 2 and not list(tmp_path.glob("a*"))

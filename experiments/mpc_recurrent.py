"""Does a student with memory get past the plateau? (issue 17, a diagnostic)

``mpc_expert_row.py`` shows that the MPC expert balances because of its warm start, a plan it keeps from step to
step: without it, the expert survives 1.2 s, where the memoryless students plateau. This script fits a
recurrent student (a GRU over the policy observation, then an MLP head) to the same labels as
``mpc_privileged.py``'s memoryless ``student_goal`` (an ``mpc_dagger.py`` run that saved its label frames),
episode by episode (an episode ends where the label frames jump: a restart), with the same held-out
trajectories and early stopping, and measures both in closed loop (C MuJoCo, held-out clips, the hidden state
zero at each env's start, as in training).

    python experiments/mpc_recurrent.py --motions lib.npz --run RUN --holdout NAME ... --out DIR
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))

log = logging.getLogger("mpc_recurrent")


def episodes(frames: np.ndarray, env: np.ndarray, round_sizes: list[int]) -> list[np.ndarray]:
    """Row indices of each episode: an env's rows of a round, in step order, cut where its next label's frame
    is not the next frame (a restart); an episode also ends at the round's end."""
    out, start = [], 0
    for size in round_sizes:
        in_round = env[start : start + size]
        for e in np.unique(in_round):
            r = start + np.nonzero(in_round == e)[0]
            cut = np.nonzero(frames[r[1:]] != frames[r[:-1]] + 1)[0] + 1
            out += [seg for seg in np.split(r, cut) if len(seg)]
        start += size
    if start != len(frames):
        raise SystemExit(f"rounds name {start} labels, labels.npz holds {len(frames)}")
    return out


class Recurrent(nn.Module):
    def __init__(self, x: torch.Tensor, hidden: int = 256, out: int = 19, min_std: float = 1e-2):
        super().__init__()
        self.register_buffer("mean", x.mean(0))
        self.register_buffer("std", x.std(0, unbiased=False).clamp_min(min_std))
        self.gru = nn.GRU(x.shape[1], hidden, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, 128), nn.ELU(), nn.Linear(128, out))

    def forward(self, x: torch.Tensor, h: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, T, D) -> actions (B, T, 19), last hidden (1, B, H)."""
        y, h = self.gru((x - self.mean) / self.std, h)
        return self.head(y), h


def pad(eps: list[np.ndarray], x: np.ndarray, y: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    t = max(len(e) for e in eps)
    xs = torch.zeros(len(eps), t, x.shape[1])
    ys = torch.zeros(len(eps), t, y.shape[1])
    mask = torch.zeros(len(eps), t, dtype=torch.bool)
    for i, e in enumerate(eps):
        xs[i, : len(e)] = torch.as_tensor(x[e])
        ys[i, : len(e)] = torch.as_tensor(y[e])
        mask[i, : len(e)] = True
    return xs, ys, mask


def fit_recurrent(x, y, train_eps, val_eps, *, epochs: int, lr: float, batch: int, seed: int):
    torch.manual_seed(seed)
    xt, yt, mt = pad(train_eps, x, y)
    xv, yv, mv = pad(val_eps, x, y)
    model = Recurrent(torch.as_tensor(x[np.concatenate(train_eps)]))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    mse = lambda p, t, m: ((p - t).square().mean(-1) * m).sum() / m.sum()  # noqa: E731
    hist, best, best_state = [], math.inf, None
    for _ in range(epochs):
        perm = torch.randperm(len(xt), generator=g)
        tot, n = 0.0, 0
        for s in range(0, len(xt), batch):
            i = perm[s : s + batch]
            loss = mse(model(xt[i])[0], yt[i], mt[i])
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot, n = tot + float(loss.detach()) * int(mt[i].sum()), n + int(mt[i].sum())
        with torch.no_grad():
            v = float(mse(model(xv)[0], yv, mv))
        hist.append((tot / n, v))
        if v < best:
            best, best_state = v, copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    k = int(np.argmin([v for _, v in hist]))
    return model.eval(), {"train_mse": hist[k][0], "val_mse": hist[k][1], "best_epoch": k + 1, "epochs": epochs}


def recurrent_policy(model: Recurrent):
    """An expert factory for ``closed_loop.measure``: one run per factory call, the hidden state zero at its
    first step (each env starts there)."""

    def make(roll):
        state = {"h": None}

        def policy(obs: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                a, state["h"] = model(obs.float()[:, None], state["h"])
            return a[:, 0]

        return policy

    return make


def main(argv=None) -> None:
    from mpc_privileged import add_run_arguments

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_run_arguments(p)
    p.add_argument("--batch", type=int, default=16, help="episodes per batch")
    p.add_argument("--eval-envs", type=int, default=64)
    p.add_argument("--eval-horizon-s", type=float, default=4.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")

    from mpc_privileged import fit_student, load_split, student_policy

    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg
    from warploco.imitation import closed_loop as CL

    t0 = time.perf_counter()
    lib, obs, act, env, frames, rounds, val = load_split(args)
    sizes = np.diff([0] + [r["labels"] for r in rounds]).tolist()
    eps = episodes(frames, env, sizes)  # an episode is one env's rows: wholly train or wholly validation
    tr = [e for e in eps if not val[e[0]]]
    va = [e for e in eps if val[e[0]]]
    x, y = obs.astype(np.float32), act.astype(np.float32)
    rec, fit_rec = fit_recurrent(x, y, tr, va, epochs=args.epochs, lr=args.lr, batch=args.batch, seed=args.seed)
    mlp, fit_mlp = fit_student(x, y, val, epochs=args.epochs, lr=1e-3, batch=512, seed=args.seed)
    fits = {"student_goal": fit_mlp, "student_recurrent": fit_rec}
    for n, f in fits.items():
        log.info("%s: train MSE %.4f, val MSE %.4f (epoch %d)", n, f["train_mse"], f["val_mse"], f["best_epoch"])
    cfg = CL.ClosedLoopCfg(num_envs=args.eval_envs, horizon_s=args.eval_horizon_s, seed=args.seed + 1000)
    experts = {"student_goal": student_policy(mlp, lib, reference=False), "student_recurrent": recurrent_policy(rec)}
    rows = CL.measure(lib, {}, cfg, clips=list(args.holdout), engine="mujoco", env_cfg=EnvCfg(), experts=experts)
    print(CL.format_table(rows, title="C MuJoCo, held-out clips"))
    meta = {"script": "experiments/mpc_recurrent.py", "args": {k: str(v) for k, v in vars(args).items()}}
    report = {"labels": len(obs), "episodes": {"train": len(tr), "val": len(va)}, "fits": fits, "rows": rows,
              "wall_s": time.perf_counter() - t0, "meta": meta}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "mpc_recurrent.json", json.dumps(report, indent=1, default=float))
    print(f"{'fit':<18} {'train MSE':>10} {'val MSE':>9}")
    for n, f in fits.items():
        print(f"{n:<18} {f['train_mse']:>10.4f} {f['val_mse']:>9.4f}")


if __name__ == "__main__":
    main()

"""Issue 17, acceptance point 1 on the real library: the eq. 1 loss (the exact C MuJoCo policy step from each
pair's state) of the new pretraining against ``q_t + dt qd_t`` and the other parameter-free rows, on held-out
clips that include real motion (the two AMASS samples of ../shared/data/amass) and on the training clips.

    python experiments/issue17_heldout.py --out /tmp/i17h                    # the committed CPU run
    python experiments/issue17_heldout.py --motions lib.npz --out /tmp/x     # another library
    python experiments/issue17_heldout.py --smoke --out /tmp/x               # two CMU clips, a few epochs

The default library is the one of ``experiments/results/issue17_cpu.json`` (18 clips, 2 CMU BVH, 2 AMASS
samples, 14 synthetic): the synthetic clips (seed 0), the committed CMU BVH clips and the AMASS samples,
retargeted in one batch (written to ``--out/lib.npz``). The held-out clips are those of issue17_cpu.json.

Rows: the parameter-free predictors (zero_action, copy, extrapolate, replay), the dynamics label (expert, a
floor that sees the next reference frame), and actors trained on the same labels by
:func:`warploco.imitation.dagger.pretrain` with one configuration change each:

* ``previous recipe``: random initialisation, Adam 1e-3 constant, 20 epochs, no relinearisation (main at d722b6f);
* ``random init``: the new schedule and relinearisation, but rsl-rl's random initialisation;
* ``lr 1e-3``: the new pretraining at a 10x larger learning rate;
* ``no relinearisation``: the new pretraining without :func:`warploco.imitation.pretrain.relinearise`;
* ``anchor decay 30``: the new pretraining with ``anchor_decay = 30`` (L2-SP towards the initial weights);
* ``noise copies``: the new pretraining plus 4 perturbed copies of each state (0.01 rad, 0.2 rad/s);
* ``new pretraining``: ``PretrainCfg()`` defaults (init = extrapolate, Adam 1e-4 cosine, 60 epochs, 2 x 20
  epochs relinearised, no anchor decay); with ``--dagger N`` also ``+ corrective DAgger``.

One more parameter-free row, ``last_action``: the PD target of the observation's last action, which for a
reference pair is the dynamics label of frame t - 1 (so it sees the expert's previous answer; an actor reads it).

Prints the table last; writes ``issue17_heldout.json`` under ``--out`` (atomically).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("issue17_heldout")
REPO = Path(__file__).resolve().parents[1]
AMASS = REPO.parent / "shared" / "data" / "amass"
HELDOUT = (
    "bounce_armswing_poses",
    "seated_manipulation_poses",
    "Synthetic/turn_in_place_right_s0_poses",
    "Synthetic/walk_turn_right_s0_poses",
)


def synthetic_specs():
    """The 14 synthetic clips of the library (``experiments/retarget_bench.py``'s first 14, seed 0): a stooped
    walk (trunk pitched 45 deg), a fast walk, then the default specs."""
    import math

    from warploco.imitation import synthetic

    extra = (
        synthetic.ClipSpec("stooped_walk", 6.0, speed=0.8, trunk_pitch=math.pi / 4),
        synthetic.ClipSpec("walk_1p8", 5.0, speed=1.8),
    )
    return (*extra, *synthetic.CLIP_SPECS)


def build_library(out: Path, *, smoke: bool) -> Path:
    """Retarget the committed CMU BVH clips + the AMASS samples + the synthetic clips (``smoke``: the two CMU
    clips only) in one batch on the CPU, as ``experiments/retarget_bench.py --clips 18`` does."""
    from warploco.imitation import default_set, retarget, synthetic

    files = list(default_set.default_clip_files())
    with tempfile.TemporaryDirectory(prefix="i17_") as tmp:
        if not smoke:
            amass = sorted(AMASS.glob("*_poses.npz"))
            if not amass:
                raise FileNotFoundError(f"no AMASS samples (*_poses.npz) in {AMASS}")
            files += amass
            for spec in synthetic_specs():
                path = Path(tmp) / "Synthetic" / f"{spec.name}_s0_poses.npz"
                synthetic.write_clip(path, *synthetic.synthesize(spec, seed=0))
                files.append(path)
        res = retarget.retarget_files(files, amass_root=Path(tmp), device="cpu", strict=True)
    res.library.save(out)
    return out


def per_clip(samples, targets: np.ndarray, lab, cfg, names) -> dict:
    from warploco.imitation import pretrain as P

    out = {}
    for c in sorted(set(samples.clip.tolist())):
        idx = torch.nonzero(samples.clip == c)[:, 0]
        out[names[c]] = P.exact_loss(samples.subset(idx), targets[idx.numpy()], lab, cfg)["total"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--motions", type=Path, default=None, help="motion library (default: build the 18-clip set)")
    ap.add_argument("--holdout", nargs="*", default=None, help="held-out clips (default: issue17_cpu.json's)")
    ap.add_argument("--dagger", type=int, default=1, help="corrective DAgger rounds after the new pretraining")
    ap.add_argument("--dagger-envs", type=int, default=16)
    ap.add_argument("--smoke", action="store_true", help="two CMU clips, a few epochs (tests the code path)")
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    from warploco.atomic import write_text_atomic
    from warploco.imitation import dagger as D
    from warploco.imitation import pretrain as P
    from warploco.rl.presets import get_preset

    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    motions = a.motions or build_library(a.out / "lib.npz", smoke=a.smoke)
    preset = get_preset("paper")
    env_cfg, policy_cfg = preset.env, preset.runner.policy
    lib = P.load_library(motions, policy_dt=env_cfg.policy_dt)
    holdout = tuple(a.holdout) if a.holdout is not None else (("cmu_02_01_walk",) if a.smoke else HELDOUT)
    small = dict(epochs=2, relinearise_epochs=1) if a.smoke else {}
    new = P.PretrainCfg(holdout_clips=holdout, log_every=10, **small)
    variants = {
        "actor: previous recipe (random init, lr 1e-3 constant, 20 ep)": dataclasses.replace(
            new,
            init="random",
            learning_rate=1e-3,
            lr_schedule="constant",
            epochs=small.get("epochs", 20),
            relinearise_rounds=0,
        ),
        "actor: new pretraining but random init": dataclasses.replace(new, init="random"),
        "actor: new pretraining but lr 1e-3": dataclasses.replace(new, learning_rate=1e-3),
        "actor: new pretraining but no relinearisation": dataclasses.replace(new, relinearise_rounds=0),
        "actor: new pretraining + anchor decay 30": dataclasses.replace(new, anchor_decay=30.0),
        f"actor: new pretraining + {1 if a.smoke else 4} noise copies (0.01 rad, 0.2 rad/s)": dataclasses.replace(
            new, noise_copies=1 if a.smoke else 4, noise_q=0.01, noise_qd=0.2
        ),
        "actor: new pretraining": new,
    }
    lab = P.Labeller.make(env_cfg)
    labelled = {0: D.label_library(lib, new, env_cfg=env_cfg, labeller=lab, device=a.device)}
    base = labelled[0]
    splits = {"train": base.data.subset(torch.arange(len(base.labels.loss))), "heldout": base.heldout}
    rows = P.loss_table({}, splits, lab, new, env_cfg)  # parameter-free rows and the expert
    rows.insert(
        len(P.BASELINES),
        {
            "predictor": "last_action",
            **{k: P.exact_loss(s, _targets("last_action", s, env_cfg), lab, new) for k, s in splits.items()},
        },
    )
    names = lib.clip_names
    clips = {r["predictor"]: per_clip(base.heldout, _targets(r["predictor"], base.heldout, env_cfg), lab, new, names)
             for r in rows}  # fmt: skip
    runs = {}
    for name, cfg in variants.items():
        if cfg.noise_copies not in labelled:
            labelled[cfg.noise_copies] = D.label_library(lib, cfg, env_cfg=env_cfg, labeller=lab, device=a.device)
        dcfg = D.DaggerCfg(rounds=a.dagger if cfg is new else 0, num_envs=2 if a.smoke else a.dagger_envs,
                           horizon_s=0.1 if a.smoke else 1.0, epochs=1 if a.smoke else 5)  # fmt: skip
        tr = time.perf_counter()
        res = D.pretrain(lib, cfg, dcfg, env_cfg=env_cfg, policy_cfg=policy_cfg, device=a.device, progress=False,
                         labelled=labelled[cfg.noise_copies])  # fmt: skip
        actors = {name: res.actor_reference}
        if dcfg.rounds > 0:
            actors[name + " + corrective DAgger"] = res.actor
        for k, act in actors.items():
            scale = env_cfg.control.action_scale
            rows.append(
                {
                    "predictor": k,
                    **{sp: P.exact_loss(s, P.actor_targets(act, s, scale), lab, new) for sp, s in splits.items()},
                }
            )
            clips[k] = per_clip(base.heldout, P.actor_targets(act, base.heldout, env_cfg.control.action_scale), lab,
                                new, names)  # fmt: skip
        runs[name] = {"pretrain_cfg": dataclasses.asdict(cfg), "dagger_cfg": dataclasses.asdict(dcfg),
                      "wall_s": time.perf_counter() - tr, "dagger_rounds": res.rounds,
                      "history_last": res.log.history[-1]}  # fmt: skip
        log.info("%s: %.0f s", name, runs[name]["wall_s"])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    dirty = subprocess.run(["git", "status", "--porcelain", "--", "warploco"], cwd=REPO, capture_output=True, text=True)
    ext = rows[[r["predictor"] for r in rows].index("extrapolate")]["heldout"]["total"]
    ours = rows[[r["predictor"] for r in rows].index("actor: new pretraining")]["heldout"]["total"]
    report = {
        "issue": 17,
        "what": "exact eq. 1 loss (C MuJoCo policy step from each pair's state) per predictor, train / held-out pairs",
        "machine": "CPU only (no GPU), 2 shared cores; C MuJoCo",
        "code_commit": commit.stdout.strip() + (" (+ uncommitted warploco changes)" if dirty.stdout.strip() else ""),
        "uncommitted_warploco_files": dirty.stdout.splitlines(),
        "motions_sha256": hashlib.sha256(Path(motions).read_bytes()).hexdigest(),
        "command": " ".join(["python experiments/issue17_heldout.py", *sys.argv[1:]]),
        "motions": str(motions),
        "clips": {n: int(lib.clip_length[i]) for i, n in enumerate(names)},
        "train_clips": [names[c] for c in base.train_clips],
        "heldout_clips": [names[c] for c in base.heldout_clips],
        "num_pairs": {"train": len(splits["train"]), "heldout": len(splits["heldout"])},
        "rows": rows,
        "heldout_per_clip_total": clips,
        "runs": runs,
        "new_pretraining_beats_extrapolate_heldout": bool(ours < ext),
        "wall_s": time.perf_counter() - t0,
    }
    write_text_atomic(a.out / "issue17_heldout.json", json.dumps(report, indent=2, default=str) + "\n")
    width = max(len(r["predictor"]) for r in rows) + 2
    print(f"\nper held-out clip, eq. 1 total ({', '.join(report['heldout_clips'])}):")
    for k, v in clips.items():
        print(f"{k:<{width}}" + "".join(f"{x:>12.6f}" for x in v.values()))
    print(f"\neq. 1 on the MuJoCo next state ({report['num_pairs']['train']} train / "
          f"{report['num_pairs']['heldout']} held-out pairs; {report['code_commit']}, CPU)")  # fmt: skip
    print(f"{'predictor':<{width}}{'train':>12}{'held-out':>12}{'held q':>12}{'held e':>12}{'held r':>12}")
    for r in rows:
        t, h = r["train"], r["heldout"]
        print(f"{r['predictor']:<{width}}{t['total']:>12.6f}{h['total']:>12.6f}{h['q']:>12.6f}{h['e']:>12.6f}"
              f"{h['r']:>12.6f}")  # fmt: skip
    print(
        f"new pretraining {ours:.6f} vs extrapolate {ext:.6f} on held-out: {'beats' if ours < ext else 'DOES NOT beat'}"
    )


def _targets(name: str, samples, env_cfg) -> np.ndarray:
    from warploco.imitation import pretrain as P

    if name == "expert":
        return samples.target0.cpu().double().numpy()
    if name == "last_action":
        from warploco import robot
        from warploco.kernels import observations as k_obs

        la = samples.obs[:, k_obs.POLICY_SLICES["last_action"]].cpu().double().numpy()
        return robot.H1.default_joint_pos + env_cfg.control.action_scale * la
    return P.baseline_targets(name, samples, env_cfg.policy_dt)


if __name__ == "__main__":
    main()

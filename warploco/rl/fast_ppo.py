"""rsl-rl's PPO with the waste taken out of the update and the rollout's inference (issue 18).

:class:`FastPPO` subclasses ``rsl_rl.algorithms.PPO`` (5.5.1) and keeps its algorithm: the same
GAE (``compute_returns`` is rsl-rl's), the same permutation of the batch (one ``randperm`` per update
at the same point of the RNG stream, reused by every epoch, as ``RolloutStorage.mini_batch_generator``
does), the same forward calls (the actor's stochastic forward, its log-prob, entropy and KL methods,
the critic), the same clipped surrogate, clipped value loss, entropy bonus, adaptive learning rate on
the KL (same thresholds, factors and bounds, evaluated per minibatch before that minibatch's step),
the same two ``clip_grad_norm_`` calls and the same normaliser update after the epochs. What changes:

* The batch is packed once per update into one flat device tensor in shuffled order; a minibatch is
  a contiguous slice copied into a static buffer (no per-minibatch TensorDict gathers).
* The learning rate lives on the device (a float64 master, stepped exactly as rsl-rl's Python float,
  and a float32 copy read by Adam): no host sync for the KL test inside the epoch loop.
* On CUDA Adam is ``torch.optim.Adam(fused=True, capturable=True)`` reading the lr tensor (step
  counters on the device); on the CPU it is rsl-rl's Adam with the lr set from the device value.
  The loss statistics are summed on the device and read once per update (one host sync).
* On CUDA (``cuda_graph=True``, single process) the whole minibatch step (forward, loss, backward,
  grad-norm clips, Adam) is captured in one CUDA graph after two eager warm-up steps, and so is the
  rollout's inference (:meth:`act`: actor forward + sample, critic, log-prob). The CPU runs eagerly.

Checkpoints are rsl-rl's format: :meth:`save` writes a float learning rate and CPU step counters with
Adam's default flags, so a stock ``PPO`` loads them and :meth:`load` takes stock checkpoints.

The equivalence with the stock update is tested on the CPU (``tests/test_fast_ppo.py``): same
parameters, optimizer state, learning rate and loss dict to float tolerance. On CUDA the numerical
differences are Adam's fused kernel and its float32 lr.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import chain

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

log = logging.getLogger(__name__)

CLASS_NAME = "warploco.rl.fast_ppo:FastPPO"
"""What ``algorithm["class_name"]`` names to get this class from rsl-rl."""

CAPTURE_MODES = ("global", "thread_local", "relaxed")
"""``torch.cuda.graph``'s ``capture_error_mode`` values (CUDA's stream-capture modes)."""

WARMUP_STEPS = 2
"""Eager calls (on a side stream) before a CUDA graph is captured (lazy init of Adam state, cuBLAS)."""


class FastPPO(PPO):
    """``rsl_rl.algorithms.PPO`` with a device-resident update and CUDA-graph capture (module docstring).

    Args:
        cuda_graph: On CUDA in a single process, capture the minibatch step and :meth:`act` in CUDA
            graphs (ignored on the CPU and in multi-GPU runs, which run the same code eagerly).
        tf32_matmul: On CUDA, let float32 matmuls use TF32 tensor cores
            (``torch.set_float32_matmul_precision("high")``, process-wide; off: full float32).
        Everything else: as ``rsl_rl.algorithms.PPO`` (``use_mixed_precision``: its bf16 autocast of
        the forward pass and loss). Not supported (``ValueError``): recurrent models, RND, symmetry,
        optimizers other than Adam.
    """

    def __init__(self, actor, critic, storage, *, cuda_graph: bool = True, tf32_matmul: bool = False,
                 cuda_graph_capture_mode: str = "global", **kw) -> None:  # fmt: skip
        if cuda_graph_capture_mode not in CAPTURE_MODES:
            raise ValueError(f"FastPPO: cuda_graph_capture_mode must be one of {CAPTURE_MODES}, got "
                             f"{cuda_graph_capture_mode!r}")  # fmt: skip
        self._capture_mode = cuda_graph_capture_mode
        for key in ("rnd_cfg", "symmetry_cfg"):
            if kw.get(key):
                raise ValueError(f"FastPPO: {key} is not supported (use rsl-rl's PPO: algorithm.fast = False)")
        if kw.get("optimizer", "adam") != "adam":
            raise ValueError(f"FastPPO: optimizer must be 'adam', got {kw['optimizer']!r}")
        if actor.is_recurrent or critic.is_recurrent:
            raise ValueError("FastPPO: recurrent models are not supported (algorithm.fast = False)")
        super().__init__(actor, critic, storage, **kw)
        dev = torch.device(self.device)
        self._cuda = dev.type == "cuda"
        if tf32_matmul and self._cuda:
            torch.set_float32_matmul_precision("high")
            log.info("FastPPO: TF32 matmuls on (torch.set_float32_matmul_precision('high'))")
        self._use_graph = bool(cuda_graph) and self._cuda and not self.is_multi_gpu
        self._lr64 = torch.tensor(float(self.learning_rate), dtype=torch.float64, device=dev)
        self._lr32 = torch.tensor(float(self.learning_rate), dtype=torch.float32, device=dev)
        # same parameter order as PPO.__init__ (optimizer state indices match stock checkpoints). On the
        # CPU: rsl-rl's Adam with a float lr set from the device value each step (no device to sync
        # with; the fused CPU kernel is slow for small tensors on few cores).
        params = chain(self.actor.parameters(), self.critic.parameters())
        if self._cuda:
            self.optimizer = torch.optim.Adam(params, lr=self._lr32, fused=True, capturable=True)
        else:
            self.optimizer = torch.optim.Adam(params, lr=float(self.learning_rate))
        self._params = [p for g in self.optimizer.param_groups for p in g["params"]]
        self._loss_sum = torch.zeros(3, dtype=torch.float64, device=dev)  # value, surrogate, entropy
        self._cols: dict[str, tuple[int, int, tuple[int, ...]]] | None = None
        self._flat = self._shuffled = self._mb = None
        self._mb_views: dict[str, torch.Tensor] = {}
        self._obs_keys: list[str] = []
        self._side = torch.cuda.Stream(device=dev) if self._use_graph else None
        self._reset_graphs()

    # -- graphs -------------------------------------------------------------------------------------

    def _reset_graphs(self) -> None:
        self._train_graph = None
        self._train_sig: tuple[bool, ...] | None = None
        self._train_warm = 0
        self._act_graph = None
        self._act_warm = 0
        self._act_in: dict[str, torch.Tensor] | None = None
        self._act_out = None

    @contextmanager
    def _on_side_stream(self) -> Iterator[None]:
        main = torch.cuda.current_stream(self._side.device)
        self._side.wait_stream(main)
        with torch.cuda.stream(self._side):
            yield
        main.wait_stream(self._side)

    # -- rollout ------------------------------------------------------------------------------------

    def act(self, obs: TensorDict) -> torch.Tensor:
        """As ``PPO.act``; on CUDA one graph replay (after :data:`WARMUP_STEPS` eager calls).

        The returned actions and the transition's tensors are the graph's static outputs: valid until
        the next call (rsl-rl copies them into the storage in ``process_env_step`` before that)."""
        if not self._use_graph:
            return super().act(obs)
        if self._act_graph is None and self._act_warm < WARMUP_STEPS:
            self._act_warm += 1
            with self._on_side_stream():
                return super().act(obs)
        if self._act_graph is None and not self._try_capture(self._capture_act, obs):
            return super().act(obs)
        for k, buf in self._act_in.items():
            buf.copy_(obs[k])
        self._act_graph.replay()
        actions, values, log_prob, params = self._act_out
        t = self.transition
        t.hidden_states = (None, None)  # feed-forward models (checked in __init__)
        t.actions, t.values, t.actions_log_prob, t.distribution_params = actions, values, log_prob, params
        t.observations = obs
        return actions

    def _capture_act(self, obs: TensorDict) -> None:
        keys = sorted(set(self.actor.obs_groups) | set(self.critic.obs_groups))
        with torch.inference_mode(False):  # plain tensors: writable in and out of inference mode
            self._act_in = {k: torch.zeros_like(obs[k]) for k in keys}
        for k, buf in self._act_in.items():
            buf.copy_(obs[k])
        g = torch.cuda.CUDAGraph()
        with torch.no_grad(), torch.cuda.graph(g, stream=self._side, capture_error_mode=self._capture_mode):
            actions = self.actor(self._act_in, stochastic_output=True)  # the calls of PPO.act
            values = self.critic(self._act_in)
            log_prob = self.actor.get_output_log_prob(actions)
            params = tuple(self.actor.output_distribution_params)
        self._act_out = (actions, values, log_prob, params)
        self._act_graph = g
        log.info("FastPPO: rollout inference captured in a CUDA graph")

    # -- update -------------------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        """PPO's optimisation epochs over the storage; returns the mean losses (``PPO.update``'s dict)."""
        st = self.storage
        batch = st.num_envs * st.num_transitions_per_env
        mb = batch // self.num_mini_batches
        # the permutation of RolloutStorage.mini_batch_generator, drawn at the same point
        indices = torch.randperm(self.num_mini_batches * mb, requires_grad=False, device=self.device)
        self._pack(indices, batch, mb)
        self._loss_sum.zero_()
        for _ in range(self.num_learning_epochs):
            for i in range(self.num_mini_batches):
                self._mb.copy_(self._shuffled[i * mb : (i + 1) * mb])
                self._run_step()
        obs = st.observations.flatten(0, 1)
        with _buffers_kept_in_place(self.actor, self.critic):  # the graphs read the normaliser buffers
            self.actor.update_normalization(obs)
            self.critic.update_normalization(obs)
        num_updates = self.num_learning_epochs * self.num_mini_batches
        vals = torch.cat([self._loss_sum / num_updates, self._lr64.view(1)]).tolist()  # the one host sync
        self.learning_rate = vals[3]
        st.clear()
        return {"value": vals[0], "surrogate": vals[1], "entropy": vals[2]}

    def _pack(self, indices: torch.Tensor, batch: int, mb: int) -> None:
        """Copy the storage into one flat (batch, F) tensor and gather it in ``indices`` order."""
        st = self.storage
        fields = [(f"obs.{k}", st.observations[k]) for k in sorted(st.observations.keys())]
        fields += [
            ("actions", st.actions),
            ("values", st.values),
            ("returns", st.returns),
            ("advantages", st.advantages),  # rebound by compute_returns: read here, every update
            ("old_log_prob", st.actions_log_prob),
        ]
        fields += [(f"old_param.{i}", p) for i, p in enumerate(st.distribution_params)]
        if self._cols is None or self._flat.shape[0] != batch or self._mb.shape[0] != mb:
            cols, c = {}, 0
            for name, t in fields:
                if t.dtype != torch.float32:
                    raise ValueError(f"FastPPO: storage field {name} is {t.dtype}, expected float32")
                shape = tuple(t.shape[2:])
                w = int(torch.Size(shape).numel())
                cols[name] = (c, c + w, shape)
                c += w
            dev = torch.device(self.device)
            with torch.inference_mode(False):
                self._flat = torch.empty(batch, c, device=dev)
                self._shuffled = torch.empty(indices.numel(), c, device=dev)
                self._mb = torch.empty(mb, c, device=dev)
            self._cols = cols
            self._mb_views = {n: self._mb[:, a:b].view(mb, *s) for n, (a, b, s) in cols.items()}
            self._obs_keys = [n[4:] for n in cols if n.startswith("obs.")]
            self._train_graph = None  # new buffers: capture again
            self._train_warm = 0
        with torch.no_grad():
            for name, t in fields:
                a, b, _ = self._cols[name]
                self._flat[:, a:b].copy_(t.reshape(batch, b - a))
            torch.index_select(self._flat, 0, indices, out=self._shuffled)

    def _run_step(self) -> None:
        if not self._use_graph:
            self._minibatch_step(self._mb_views)
            return
        sig = tuple(p.requires_grad for p in self._params)
        if self._train_graph is not None and sig != self._train_sig:  # e.g. a frozen actor (critic warm-up)
            self._train_graph, self._train_warm = None, 0
        if self._train_graph is None:
            if self._train_warm < WARMUP_STEPS:  # real steps, eager (they create Adam's state)
                self._train_warm += 1
                with self._on_side_stream():
                    self._minibatch_step(self._mb_views)
                return
            if not self._try_capture(self._capture_step, sig):
                self._minibatch_step(self._mb_views)
                return
        self._train_graph.replay()

    def _capture_step(self, sig: tuple[bool, ...]) -> None:
        self.optimizer.zero_grad(set_to_none=True)  # backward in the graph writes fresh grads
        g = torch.cuda.CUDAGraph()
        with torch.cuda.graph(g, stream=self._side, capture_error_mode=self._capture_mode):
            self._minibatch_step(self._mb_views, zero_grad=False)
        self._train_graph, self._train_sig = g, sig
        log.info("FastPPO: minibatch step captured in a CUDA graph")

    def _try_capture(self, capture, arg) -> bool:
        """Run ``capture(arg)``; on failure log it and go on without graphs (nothing ran: a capture
        records, it does not execute, so the caller runs the work eagerly)."""
        try:
            capture(arg)
            return True
        except Exception as e:  # a capture refused by CUDA or torch: the eager path is the same code
            log.warning(
                "FastPPO: CUDA graph capture of %s failed (%s: %s); continuing without graphs",
                getattr(capture, "__name__", capture),
                type(e).__name__,
                e,
                exc_info=True,
            )
            self._use_graph = False
            self._train_graph = self._act_graph = None
            why = recover_cuda_generator(self.device)
            if why is not None:
                raise RuntimeError(
                    f"FastPPO: the failed CUDA graph capture ({type(e).__name__}: {e}) left torch's random number "
                    f"generator unusable ({why}), so training cannot go on without graphs in this process: run "
                    "again with algorithm.cuda_graph = False (experiments/gpu_train.py --stock-ppo: rsl-rl's "
                    "update) or another algorithm.cuda_graph_capture_mode"
                ) from e
            return False

    def _minibatch_step(self, mb: dict[str, torch.Tensor], *, zero_grad: bool = True) -> None:
        """One gradient step of ``PPO.update`` (rsl-rl 5.5.1, feed-forward, no RND/symmetry), the KL
        test and the loss sums on the device. Tensors: ``mb[name]`` of shape (minibatch, ...)."""
        # as PPO.update: forward, KL test and losses under (optional) bf16 autocast; no autocast
        # weight cache under a graph capture (same values, recomputed per step)
        with torch.amp.autocast(
            device_type=torch.device(self.device).type,
            enabled=self.use_mixed_precision,
            dtype=torch.bfloat16,
            cache_enabled=False if self._use_graph else None,
        ):
            loss, value_loss, surrogate_loss, entropy_mean = self._losses(mb)
        if zero_grad:
            self.optimizer.zero_grad()
        loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        with torch.no_grad():
            self._loss_sum += torch.stack([x.double() for x in (value_loss, surrogate_loss, entropy_mean)])

    def _losses(self, mb: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """PPO.update's forward calls, adaptive-lr step and losses for one minibatch: (loss, value loss,
        surrogate loss, mean entropy)."""
        obs = {k: mb[f"obs.{k}"] for k in self._obs_keys}
        actions, old_values, returns = mb["actions"], mb["values"], mb["returns"]
        advantages, old_log_prob = mb["advantages"], mb["old_log_prob"]
        old_params = tuple(mb[f"old_param.{i}"] for i in range(len(self.storage.distribution_params)))
        if self.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        self.actor(obs, stochastic_output=True)
        actions_log_prob = self.actor.get_output_log_prob(actions)
        values = self.critic(obs)
        distribution_params = tuple(self.actor.output_distribution_params)
        entropy = self.actor.output_entropy

        if self.desired_kl is not None and self.schedule == "adaptive":
            with torch.no_grad():
                kl_mean = torch.mean(self.actor.get_kl_divergence(old_params, distribution_params))
                if self.is_multi_gpu:  # every rank gets the same mean, so every rank steps lr alike
                    torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                    kl_mean /= self.gpu_world_size
                lr = self._lr64
                lower = torch.clamp(lr / 1.5, min=1e-5)  # max(1e-5, lr / 1.5)
                higher = torch.clamp(lr * 1.5, max=1e-2)  # min(1e-2, lr * 1.5)
                grow = (kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0)
                new = torch.where(kl_mean > self.desired_kl * 2.0, lower, torch.where(grow, higher, lr))
                lr.copy_(new)
                self._lr32.copy_(new)
                if not self._cuda:
                    for g in self.optimizer.param_groups:
                        g["lr"] = float(lr)

        ratio = torch.exp(actions_log_prob - torch.squeeze(old_log_prob))
        surrogate = -torch.squeeze(advantages) * ratio
        surrogate_clipped = -torch.squeeze(advantages) * torch.clamp(
            ratio, 1.0 - self.clip_param, 1.0 + self.clip_param
        )
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
        if self.use_clipped_value_loss:
            value_clipped = old_values + (values - old_values).clamp(-self.clip_param, self.clip_param)
            value_losses = (values - returns).pow(2)
            value_losses_clipped = (value_clipped - returns).pow(2)
            value_loss = torch.max(value_losses, value_losses_clipped).mean()
        else:
            value_loss = (returns - values).pow(2).mean()
        entropy_mean = entropy.mean()
        loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean
        return loss, value_loss, surrogate_loss, entropy_mean

    # -- checkpoints --------------------------------------------------------------------------------

    def save(self) -> dict:
        """``PPO.save`` in the stock format: float lr, CPU step counters, Adam's default flags."""
        saved = super().save()
        osd = saved["optimizer_state_dict"]
        lr = float(self._lr64)
        for g in osd["param_groups"]:
            g.update(lr=lr, fused=None, capturable=False, foreach=None)
        osd["state"] = {
            k: {**s, "step": s["step"].detach().to("cpu", torch.float32)} if "step" in s else dict(s)
            for k, s in osd["state"].items()
        }
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """``PPO.load``, then the device lr, fused/capturable Adam and fresh graphs again."""
        out = super().load(loaded_dict, load_cfg, strict)
        lr = float(self.optimizer.param_groups[0]["lr"])
        self.learning_rate = lr
        self._lr64.fill_(lr)
        self._lr32.fill_(lr)
        if self._cuda:
            for g in self.optimizer.param_groups:
                g.update(lr=self._lr32, fused=True, capturable=True, foreach=None)
            for p, s in self.optimizer.state.items():
                if "step" in s:
                    s["step"] = s["step"].to(device=p.device, dtype=torch.float32)
        self._reset_graphs()
        return out


def recover_cuda_generator(device: str | torch.device) -> str | None:
    """After a failed CUDA graph capture, make torch's generator on ``device`` usable eagerly again.

    ``CUDAGraph.capture_end`` raises before it runs the generator's capture epilogue when CUDA refuses
    the capture, so the generator stays in capture state and every eager random draw then raises
    ("Offset increment outside graph capture"). One successful capture (of a trivial op; every capture
    registers the default generator) runs the prologue and epilogue again and ends that state.
    Returns None when the generator draws eagerly (at once or after the recovery), else why not (on the
    CPU there is no recovery: a failing draw is reported as it is)."""
    cuda = torch.device(device).type == "cuda"

    def draw_error() -> str | None:
        try:
            if cuda:
                torch.cuda.synchronize(device)
            torch.randn(1, device=device)
            return None
        except RuntimeError as e:
            return f"{type(e).__name__}: {e}"

    err = draw_error()
    if err is None or not cuda:
        return err
    try:
        g = torch.cuda.CUDAGraph()
        with torch.cuda.graph(g, stream=torch.cuda.Stream(device=device)):
            torch.ones(1, device=device).add_(1.0)
        del g
    except Exception as e:  # noqa: BLE001 - reported to the caller
        return f"{err}; the recovery capture failed too ({type(e).__name__}: {e})"
    err2 = draw_error()
    return None if err2 is None else f"{err}; still after a recovery capture ({err2})"


@contextmanager
def _buffers_kept_in_place(*modules: nn.Module) -> Iterator[None]:
    """Buffers a block rebinds (rsl-rl's normaliser assigns a new ``_std``) are copied back into the
    original tensors, so that the addresses a CUDA graph captured stay valid."""
    before = [(m, name, buf) for mod in modules for m in mod.modules() for name, buf in m._buffers.items()]
    yield
    with torch.no_grad():
        for m, name, old in before:
            new = m._buffers.get(name)
            if old is not None and new is not old and new is not None:
                old.copy_(new)
                m._buffers[name] = old

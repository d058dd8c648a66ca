"""Torch bridge for the batched forward kinematics of :mod:`warploco.kernels.fk` (eq. 1's FK(q*)).

:class:`TorchFk` is a callable ``(root_pos, root_quat, joint_q) -> points`` whose gradient flows back
into all three inputs. It is a ``torch.autograd.Function``: the forward launches the FK kernel on a
``wp.Tape`` over zero-copy ``wp.from_torch`` views of the inputs; the backward hands the incoming
gradient to ``tape.backward``, clones the input gradients Warp accumulated, and zeroes the tape.

* float32 tensors run :func:`warploco.kernels.fk.forward_kinematics` itself (the production path,
  the same kernel the retargeter and the motion library use).
* float64 tensors run the same kernel's float64 overload on float64 copies of the tables
  (:func:`warploco.kernels.fk.fk_model_float64`) so that ``torch.autograd.gradcheck`` can check the
  adjoint at double precision; the tests also check that both give the same values and gradients.

Output buffers (and the gradient buffers of the inputs) are allocated once per batch size and dtype
and reused, so on CUDA the forward + backward can be captured in a ``torch.cuda.graph`` (launches go
to torch's current stream). A workspace is handed to one pending forward at a time; a second
forward while an earlier one's graph is alive gets a fresh workspace (correct, but allocates).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import torch

from warploco.kernels import fk as k_fk
from warploco.warp_setup import init_warp

wp = init_warp()


def torch_device(device: str) -> torch.device:
    """The torch device of a Warp device string (``cpu``, ``cuda:N``)."""
    return torch.device(device if str(device).startswith("cuda") else "cpu")


# --------------------------------------------------------------------------------------------
# Workspaces and the autograd function


_TYPES = {
    torch.float32: (wp.vec3, wp.quat, wp.float32),
    torch.float64: (wp.vec3d, wp.quatd, wp.float64),
}


@dataclass(eq=False)
class _Workspace:
    """Persistent outputs (with gradients) and input-gradient buffers for one batch size and dtype."""

    xpos: wp.array
    xquat: wp.array
    points: wp.array
    grad_root_pos: torch.Tensor
    grad_root_quat: torch.Tensor
    grad_joint_q: torch.Tensor
    busy: bool = False


class TorchFk:
    """Differentiable FK for torch: ``TorchFk(model)(root_pos, root_quat, joint_q) -> points``.

    Args:
        model: FK tables (default: the H1 with its four end-effector sites, left/right hand and
            foot, on ``device``).
        device: Warp device of the default model (ignored when ``model`` is given).
    """

    def __init__(self, model: k_fk.FkModel | None = None, *, device: str | None = None) -> None:
        self.model = model if model is not None else k_fk.fk_model(device=device)
        dev = self.model.device
        self.torch_device = torch.device("cuda", dev.ordinal) if dev.is_cuda else torch.device("cpu")
        self._model64: k_fk.FkModel | None = None
        self._pool: dict[tuple[int, torch.dtype], list[_Workspace]] = {}

    @property
    def npoint(self) -> int:
        return self.model.npoint

    def __call__(self, root_pos: torch.Tensor, root_quat: torch.Tensor, joint_q: torch.Tensor) -> torch.Tensor:
        """Key-point positions [m], world frame.

        Args:
            root_pos: Root position [m]. Shape: (N, 3).
            root_quat: Root orientation (w, x, y, z), normalised inside. Shape: (N, 4).
            joint_q: Hinge angles [rad] in ``model.joint_names`` order. Shape: (N, njoint).

        All three share one floating dtype (float32 or float64) and the model's device.

        Returns:
            Shape: (N, npoint, 3), the inputs' dtype.
        """
        self._check(root_pos, root_quat, joint_q)
        return _FkFunction.apply(self, root_pos, root_quat, joint_q)

    def _check(self, root_pos, root_quat, joint_q) -> None:
        for name, t in (("root_pos", root_pos), ("root_quat", root_quat), ("joint_q", joint_q)):
            if not isinstance(t, torch.Tensor):
                raise ValueError(f"TorchFk: {name} must be a torch.Tensor, got {type(t).__name__}")
            if t.dtype not in _TYPES:
                raise ValueError(f"TorchFk: {name} must be float32 or float64, got {t.dtype}")
            if t.device != self.torch_device:
                raise ValueError(f"TorchFk: {name} is on {t.device}, the FK model on {self.torch_device}")
        n = root_pos.shape[0] if root_pos.ndim == 2 else -1
        want = {"root_pos": (n, 3), "root_quat": (n, 4), "joint_q": (n, self.model.njoint)}
        got = {"root_pos": root_pos, "root_quat": root_quat, "joint_q": joint_q}
        for name, shape in want.items():
            if n < 1 or tuple(got[name].shape) != shape:
                raise ValueError(
                    f"TorchFk: expected root_pos (N, 3), root_quat (N, 4), joint_q (N, {self.model.njoint}) "
                    f"with N >= 1; got {tuple(root_pos.shape)}, {tuple(root_quat.shape)}, {tuple(joint_q.shape)}"
                )
        if not root_pos.dtype == root_quat.dtype == joint_q.dtype:
            raise ValueError(
                f"TorchFk: inputs must share a dtype, got {root_pos.dtype}, {root_quat.dtype}, {joint_q.dtype}"
            )

    def _acquire(self, n: int, dtype: torch.dtype) -> _Workspace:
        pool = self._pool.setdefault((n, dtype), [])
        for ws in pool:
            if not ws.busy:
                return ws
        v3, qt, _ = _TYPES[dtype]
        dev, m = self.model.device, self.model

        def z(shape, dt):
            return wp.zeros(shape, dtype=dt, device=dev, requires_grad=True)

        def g(k):
            return torch.zeros(n, k, dtype=dtype, device=self.torch_device)

        ws = _Workspace(z((n, m.nbody), v3), z((n, m.nbody), qt), z((n, m.npoint), v3), g(3), g(4), g(m.njoint))
        pool.append(ws)
        return ws

    def _launch(self, rp: wp.array, rq: wp.array, jq: wp.array, ws: _Workspace, dtype: torch.dtype) -> None:
        m = self.model
        if dtype == torch.float64:
            if self._model64 is None:
                self._model64 = k_fk.fk_model_float64(m)
            m = self._model64
        data = k_fk.FkData(root_pos=rp, root_quat=rq, joint_q=jq, xpos=ws.xpos, xquat=ws.xquat, points=ws.points)
        k_fk.forward_kinematics(m, rp, rq, jq, data)


def _release(ws: _Workspace) -> None:
    ws.busy = False


def _stream(fk: TorchFk):
    """Warp work goes to torch's current stream. ``sync_enter=False``: the default would make that
    stream wait on Warp's own stream, a dependency on uncaptured work that invalidates a
    ``torch.cuda.graph`` capture (CUDA error 905); everything this bridge launches, the workspace's
    allocation and zeroing included, is issued on torch's stream, so no cross-stream wait is needed."""
    if fk.model.device.is_cuda:
        return wp.ScopedStream(wp.stream_from_torch(fk.torch_device), sync_enter=False)
    return wp.ScopedDevice(fk.model.device)


class _FkFunction(torch.autograd.Function):
    """``torch.autograd.Function`` over the Warp FK (see the module docstring)."""

    @staticmethod
    def forward(ctx, fk: TorchFk, root_pos, root_quat, joint_q):
        dtype = root_pos.dtype
        v3, qt, sc = _TYPES[dtype]
        need_grad = any(ctx.needs_input_grad[1:])
        with _stream(fk):  # a new workspace is allocated and zeroed on torch's stream
            ws = fk._acquire(root_pos.shape[0], dtype)
        inputs = [t.detach().contiguous() for t in (root_pos, root_quat, joint_q)]
        grads = (ws.grad_root_pos, ws.grad_root_quat, ws.grad_joint_q)
        arrs = [
            wp.from_torch(t, dtype=d, requires_grad=need_grad, grad=g if need_grad else None)
            for t, d, g in zip(inputs, (v3, qt, sc), grads, strict=True)
        ]
        tape = wp.Tape() if need_grad else None
        with _stream(fk):
            if tape is not None:
                with tape:
                    fk._launch(*arrs, ws, dtype)
            else:
                fk._launch(*arrs, ws, dtype)
        out = wp.to_torch(ws.points).clone()
        if tape is not None:
            # The workspace stays with this graph until autograd frees it (after a backward without
            # ``retain_graph``, or when the output is dropped): backward may run more than once.
            ws.busy = True
            weakref.finalize(ctx, _release, ws)
            ctx.fk, ctx.ws, ctx.tape, ctx.keep = fk, ws, tape, (inputs, arrs)
        return out

    @staticmethod
    def backward(ctx, grad_points):
        fk, ws, tape = ctx.fk, ctx.ws, ctx.tape
        v3 = _TYPES[grad_points.dtype][0]
        g = wp.from_torch(grad_points.contiguous(), dtype=v3)
        with _stream(fk):
            tape.backward(grads={ws.points: g})
            out = (ws.grad_root_pos.clone(), ws.grad_root_quat.clone(), ws.grad_joint_q.clone())
            tape.zero()
        return (None, *(o if need else None for o, need in zip(out, ctx.needs_input_grad[1:], strict=True)))

"""Fast path for fitting the MLP learners: Adam on MSE with the backward pass written out.

A fit of the default MLP is 2,000 steps of a 64×64 net on a few hundred rows; on a CPU each step's cost is
autograd's and the optimizer's per-tensor overhead, not arithmetic. These functions run the same steps
without autograd: the forward pass keeps each layer's pre-activation and output, the backward pass calls the
very ATen kernels autograd would (``mse_loss_backward``, ``tanh_backward``, ... and the same matmuls, with the
same operand layouts), and one Adam updates all weights, which live as views of one flat tensor (Adam is
element-wise, so one tensor or six give the same numbers). The result is the reference's bit for bit
(``tests/test_accel.py``), 1.8–3× faster for one MLP and 1.0–1.7× for the stacked ensemble, whose cost is the
members' matmuls (``python benchmarks/mlp_fit.py``, one CPU thread).

The references are ``MLPLearner``'s loop (``torch.optim.Adam`` on the torchrl ``MLP`` with ``loss.backward()``)
and ``learners._train_stacked``; each function here returns False (and trains nothing) where the reference must
run: the switch off, a tensor not on the CPU (the only device the agreement is tested on), or a net that is not
a plain stack of ``nn.Linear`` layers and one of the learners' activations, every weight its own contiguous
trainable tensor, no hooks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn
from torchrl.modules import MLP

from .. import _accel as switch

if TYPE_CHECKING:
    from ..learners import StackedMLP

__all__ = ["fit_mlp", "fit_stacked"]

_aten = torch.ops.aten


def _activation(module: nn.Module):
    """``(forward, backward(grad, pre, out))`` for one of the learners' activation modules, else None."""
    if type(module) is nn.Tanh:
        return torch.tanh, lambda g, z, h: _aten.tanh_backward(g, h)
    if type(module) is nn.ReLU and not module.inplace:
        return torch.relu, lambda g, z, h: _aten.threshold_backward(g, h, 0)
    if type(module) is nn.ELU and not module.inplace:
        a = module.alpha
        return lambda z: nn.functional.elu(z, a), lambda g, z, h: _aten.elu_backward(g, a, 1, 1, False, z)
    if type(module) is nn.GELU:
        ap = module.approximate
        return lambda z: nn.functional.gelu(z, approximate=ap), lambda g, z, h: _aten.gelu_backward(
            g, z, approximate=ap
        )
    if type(module) is nn.SiLU and not module.inplace:
        return nn.functional.silu, lambda g, z, h: _aten.silu_backward(g, z)
    return None


def _hooked(module: nn.Module) -> bool:
    return bool(module._forward_hooks or module._forward_pre_hooks or module._backward_hooks)


def _trainable(tensors) -> bool:
    """Every tensor a distinct, contiguous leaf that autograd would train (a frozen or a shared one, or another
    memory layout, and autograd would do something else)."""
    tensors = list(tensors)
    distinct = len({t.data_ptr() for t in tensors}) == len(tensors)
    return distinct and all(t.requires_grad and t.is_contiguous() for t in tensors)


def _plain_mlp(net: nn.Module):
    """``(linears, activation)`` of a ``Linear, act, Linear, ..., Linear`` stack (an ``nn.Sequential`` or a
    torchrl ``MLP`` as ``MLPLearner`` builds it) with one activation, every weight trainable, no hooks; else
    None."""
    if type(net) not in (nn.Sequential, MLP) or not isinstance(getattr(net, "out_features", 0), int):
        return None  # (a subclass may have its own forward; a torchrl MLP with a shaped out_features reshapes)
    layers = list(net)
    linears, acts = layers[0::2], layers[1::2]
    if len(layers) % 2 == 0 or not all(type(m) is nn.Linear and m.bias is not None for m in linears):
        return None
    if len(set(map(id, linears))) != len(linears) or any(_hooked(m) for m in (net, *layers)):
        return None
    if not _trainable(t for m in linears for t in (m.weight, m.bias)):
        return None
    if acts and len({repr(a) for a in acts}) != 1:  # one activation, with one configuration
        return None
    act = _activation(acts[0]) if acts else (None, None)
    return None if act is None else (linears, act)


def _flat(tensors: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, list, list]:
    """One flat copy of ``tensors`` and a zero gradient buffer, with views of each shaped like its tensor."""
    flat = torch.cat([t.detach().reshape(-1) for t in tensors])
    grad = torch.zeros_like(flat)
    sizes, shapes = [t.numel() for t in tensors], [t.shape for t in tensors]
    return (
        flat,
        grad,
        [v.view(s) for v, s in zip(flat.split(sizes), shapes)],
        [v.view(s) for v, s in zip(grad.split(sizes), shapes)],
    )


#: ``torch.optim.Adam``'s defaults, which the learners use (``betas``, ``eps``; no amsgrad, no maximize)
BETA1, BETA2, EPS = 0.9, 0.999, 1e-8


class _Adam:
    """``torch.optim.Adam(lr, weight_decay)`` with its other defaults, on one tensor and its gradient buffer:
    the very operations of torch's single-tensor Adam (``torch.optim.adam._single_tensor_adam``), without the
    optimizer's per-step bookkeeping (a third of a small fit's time)."""

    def __init__(self, param: torch.Tensor, grad: torch.Tensor, lr: float, weight_decay: float) -> None:
        self.param, self.grad, self.lr, self.weight_decay = param, grad, lr, weight_decay
        self.exp_avg, self.exp_avg_sq = torch.zeros_like(param), torch.zeros_like(param)
        self.t = 0

    def step(self) -> None:
        self.t += 1
        grad = self.grad if self.weight_decay == 0 else self.grad.add(self.param, alpha=self.weight_decay)
        self.exp_avg.lerp_(grad, 1 - BETA1)
        self.exp_avg_sq.mul_(BETA2).addcmul_(grad, grad, value=1 - BETA2)
        step_size = self.lr / (1 - BETA1 ** float(self.t))
        denom = (self.exp_avg_sq.sqrt() / (1 - BETA2 ** float(self.t)) ** 0.5).add_(EPS)
        self.param.addcdiv_(self.exp_avg, denom, value=-step_size)


def _on_cpu(*tensors: torch.Tensor) -> bool:
    return all(t.device.type == "cpu" for t in tensors)


def fit_mlp(net: nn.Module, xs: torch.Tensor, ys: torch.Tensor, batches, lr: float, weight_decay: float) -> bool:
    """Train ``net`` in place as ``torch.optim.Adam(net.parameters(), lr, weight_decay)`` on
    ``mse_loss(net(xs[idx]), ys[idx])`` would, one step per ``idx`` in ``batches``; False where the reference
    must run (nothing trained)."""
    plain = _plain_mlp(net)
    if not switch._ENABLED or plain is None or not _on_cpu(xs, ys, *net.parameters()):
        return False
    linears, (forward, backward) = plain
    tensors = [t for m in linears for t in (m.weight, m.bias)]
    flat, grad, views, grads = _flat(tensors)
    w, b, gw, gb = views[0::2], views[1::2], grads[0::2], grads[1::2]
    opt = _Adam(flat, grad, lr, weight_decay)  # grad: filled in place each step, as backward() would fill it
    one, last = torch.ones((), dtype=xs.dtype), len(linears) - 1
    for idx in batches:
        outs, pres = [xs[idx]], [None]
        for j in range(last + 1):
            z = torch.addmm(b[j], outs[-1], w[j].t())  # nn.Linear
            pres.append(z)
            outs.append(forward(z) if j < last else z)
        g = _aten.mse_loss_backward(one, outs[-1], ys[idx], 1)  # reduction "mean"
        for j in range(last, -1, -1):
            torch.mm(g.t(), outs[j], out=gw[j])
            torch.sum(g, 0, out=gb[j])
            if j:
                g = backward(g.mm(w[j]), pres[j], outs[j])
        opt.step()
    with torch.no_grad():
        for p, v in zip(tensors, views):
            p.copy_(v)
    return True


def fit_stacked(
    net: StackedMLP, xs: torch.Tensor, ys: torch.Tensor, batches: torch.Tensor, lr: float, weight_decay: float
) -> bool:
    """Train a ``StackedMLP`` in place as ``learners._train_stacked`` would (member k on rows
    ``batches[k, s]`` of ``xs[k], ys[k]`` at step s, the loss the members' summed MSE); False where the
    reference must run."""
    act = _activation(net.activation)
    tensors = [t for pair in zip(net.weights, net.biases) for t in pair]
    if not switch._ENABLED or act is None or not _on_cpu(xs, ys, batches, *tensors):
        return False
    from ..learners import StackedMLP  # (learners imports this module)

    if type(net) is not StackedMLP or any(_hooked(m) for m in net.modules()) or not _trainable(tensors):
        return False
    forward, backward = act
    flat, grad, views, grads = _flat(tensors)
    w, b, gw, gb = views[0::2], views[1::2], grads[0::2], grads[1::2]
    opt = _Adam(flat, grad, lr, weight_decay)
    rows, last = torch.arange(xs.shape[0])[:, None], len(w) - 1
    # autograd's chain for (d ** 2).mean(dim=(1, 2)).sum(): sum -> mean (÷ numel) -> pow (× 2 d); the same each step
    scale = torch.ones(xs.shape[0], dtype=xs.dtype).div_(batches.shape[2] * ys.shape[2])[:, None, None]
    for s in range(batches.shape[1]):
        idx = batches[:, s]
        outs, pres = [xs[rows, idx]], [None]
        for j in range(last + 1):
            z = torch.baddbmm(b[j], outs[-1], w[j])
            pres.append(z)
            outs.append(forward(z) if j < last else z)
        d = outs[-1] - ys[rows, idx]
        g = scale.expand_as(d) * (2.0 * d.pow(1.0))
        for j in range(last, -1, -1):
            torch.bmm(outs[j].transpose(1, 2), g, out=gw[j])
            torch.sum(g, 1, keepdim=True, out=gb[j])
            if j:
                g = backward(g.bmm(w[j].transpose(1, 2)), pres[j], outs[j])
        opt.step()
    with torch.no_grad():
        for p, v in zip(tensors, views):
            p.copy_(v)
    return True

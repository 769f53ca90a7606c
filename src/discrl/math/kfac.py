"""K-FAC (Martens & Grosse, 2015) as ACKTR uses it (Wu et al., 2017): Kronecker-factored Fisher blocks of
linear layers, their damped inverse through eigendecompositions, and the trust-region step size.

For a linear layer ``s = W a + b`` with per-sample inputs ``a_i`` and per-sample gradients
``g_i = d(-log p_i)/ds_i`` of the sampled log-likelihood, K-FAC takes the Fisher block of
``[W | b]`` as independent factors: ``F ~ A (x) G`` with ``A = E[a~ a~^T]`` (``a~ = [a, 1]``, the
homogeneous coordinate for the bias) and ``G = E[g g^T]``. With ``A = Q_A diag(e_A) Q_A^T`` and
``G = Q_G diag(e_G) Q_G^T``, the damped natural gradient of a gradient matrix ``V = [dW | db]`` is

    (A (x) G + lambda I)^-1 vec(V) = vec(Q_G [(Q_G^T V Q_A) / (e_G e_A^T + lambda)] Q_A^T)

(``vec`` stacks columns), and the step is scaled so that the quadratic KL of the update stays
within ``kl_clip``: ``eta = min(1, sqrt(kl_clip / (lr^2 sum_k u_k . g_k)))``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["kronecker_factors", "moving_average", "eigen", "precondition", "trust_region_scale", "KFAC"]


def kronecker_factors(inputs: Tensor, output_grads: Tensor) -> tuple[Tensor, Tensor]:
    """``A = mean_i a~_i a~_i^T`` (``a~ = [a, 1]``) and ``G = mean_i g_i g_i^T`` of one linear layer, from its
    inputs ``[B, in]`` and the per-sample gradients ``[B, out]`` of the sampled loss at its outputs."""
    a = torch.cat([inputs, torch.ones_like(inputs[:, :1])], dim=1)
    batch = inputs.shape[0]
    return a.T @ a / batch, output_grads.T @ output_grads / batch


def moving_average(old: Tensor | None, new: Tensor, decay: float) -> Tensor:
    """``decay * old + (1 - decay) * new``; ``new`` itself for the first statistics."""
    return new.clone() if old is None else decay * old + (1.0 - decay) * new


def eigen(factor: Tensor) -> tuple[Tensor, Tensor]:
    """``(Q, e)`` with ``factor = Q diag(e) Q^T``; eigenvalues below 0 (round-off) set to 0."""
    e, q = torch.linalg.eigh(factor.double())
    return q.to(factor.dtype), e.clamp(min=0.0).to(factor.dtype)


def precondition(grad: Tensor, a_eig: tuple[Tensor, Tensor], g_eig: tuple[Tensor, Tensor], damping: float) -> Tensor:
    """``(A (x) G + damping I)^-1 vec(grad)`` as a matrix shaped like ``grad = [dW | db]`` ``[out, in + 1]``."""
    (qa, ea), (qg, eg) = a_eig, g_eig
    rotated = qg.T @ grad @ qa
    return qg @ (rotated / (eg[:, None] * ea[None, :] + damping)) @ qa.T


def trust_region_scale(updates: list[Tensor], grads: list[Tensor], lr: float, kl_clip: float) -> float:
    """``min(1, sqrt(kl_clip / vFv))`` with ``vFv = lr^2 sum_k u_k . g_k``, the quadratic KL of the step
    ``lr u`` under the Fisher ``F`` with ``u = F^-1 g``."""
    vfv = lr * lr * float(sum((u * g).sum() for u, g in zip(updates, grads)))
    return 1.0 if vfv <= 0.0 else min(1.0, (kl_clip / vfv) ** 0.5)


class KFAC:
    """The K-FAC optimiser of a module whose ``nn.Linear`` layers are preconditioned (its other parameters,
    such as a log standard deviation, take the plain gradient), as the ACKTR reference runs it: running
    factors (``stats_decay``), eigendecompositions every ``inverse_every`` steps, damping plus each
    layer's weight decay, the trust-region scale, then momentum SGD, ``p -= lr (1 - momentum) v`` with
    ``v = momentum v + eta u``; the first ``cold_iter`` steps are plain momentum SGD at ``lr (1 - momentum)``.

    Use: ``with kfac.capture(): out = module(x)``; ``kfac.update_stats(loss_sampled)``; the loss's
    ``backward()``; ``kfac.step(lr)`` (which returns the trust-region scale).
    """

    def __init__(self, module: nn.Module, momentum: float, kl_clip: float, damping: float, stats_decay: float,
                 inverse_every: int, cold_iter: int, weight_decay: float = 0.0) -> None:
        self.layers = [m for m in module.modules() if isinstance(m, nn.Linear)]
        self.params = [p for p in module.parameters() if p.requires_grad]
        self.momentum, self.kl_clip, self.damping = momentum, kl_clip, damping
        self.stats_decay, self.inverse_every, self.cold_iter = stats_decay, inverse_every, cold_iter
        self.weight_decay = weight_decay
        self.factors: list[tuple[Tensor, Tensor] | None] = [None] * len(self.layers)
        self.eigens: list[tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]] | None] = [None] * len(self.layers)
        self.velocity = [torch.zeros_like(p) for p in self.params]
        self.steps = self.stats_steps = 0
        self._seen: list[tuple[Tensor, Tensor]] = []

    @contextlib.contextmanager
    def capture(self) -> Iterator[None]:
        """Record each linear layer's inputs and outputs in the forward passes inside the block."""
        self._seen = []

        def hook(layer: nn.Module, inputs: tuple[Tensor, ...], output: Tensor) -> None:
            self._seen.append((inputs[0].detach(), output))

        handles = [layer.register_forward_hook(hook) for layer in self.layers]
        try:
            yield
        finally:
            for handle in handles:
                handle.remove()

    def update_stats(self, loss_sampled: Tensor) -> None:
        """Fold the captured pass's factors into the running ones; ``loss_sampled`` is a mean over the batch
        of ``-log p`` of outputs sampled from the model, so its per-sample gradients are ``B`` times its own."""
        if len(self._seen) != len(self.layers):
            raise RuntimeError(f"captured {len(self._seen)} linear layers, expected {len(self.layers)}: one forward "
                               f"pass inside capture()")
        outputs = [out for _, out in self._seen]
        grads = torch.autograd.grad(loss_sampled, outputs, retain_graph=True)
        for i, ((a, out), g) in enumerate(zip(self._seen, grads)):
            new_a, new_g = kronecker_factors(a, g * out.shape[0])
            old = self.factors[i]
            self.factors[i] = (moving_average(None if old is None else old[0], new_a, self.stats_decay),
                               moving_average(None if old is None else old[1], new_g, self.stats_decay))
        self.stats_steps += 1
        self._seen = []

    def natural_gradients(self) -> list[Tensor]:
        """Each parameter's preconditioned gradient (plain for those outside the linear layers)."""
        grads = {id(p): (p.grad if p.grad is not None else torch.zeros_like(p)) for p in self.params}
        out = dict(grads)
        for i, layer in enumerate(self.layers):
            eig = self.eigens[i]
            if eig is None:
                continue
            v = torch.cat([grads[id(layer.weight)], grads[id(layer.bias)][:, None]], dim=1)
            u = precondition(v, eig[0], eig[1], self.damping + self.weight_decay)
            out[id(layer.weight)], out[id(layer.bias)] = u[:, :-1], u[:, -1]
        return [out[id(p)] for p in self.params]

    @torch.no_grad()
    def step(self, lr: float) -> float:
        """One update from the parameters' ``.grad``; the trust-region scale (1 for a cold step)."""
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params]
        if self.steps < self.cold_iter:
            updates, scale = grads, 1.0
        else:
            due = self.stats_steps % self.inverse_every == 0 or any(e is None for e in self.eigens)
            if due and all(f is not None for f in self.factors):
                self.eigens = [(eigen(f[0]), eigen(f[1])) for f in self.factors if f is not None]
            updates = self.natural_gradients()
            scale = trust_region_scale(updates, grads, lr, self.kl_clip)
        for p, v, u in zip(self.params, self.velocity, updates):
            v.mul_(self.momentum).add_(u, alpha=scale)
            p.sub_(v, alpha=lr * (1.0 - self.momentum))
        self.steps += 1
        return scale

    def state_dict(self) -> dict[str, Any]:
        """The running factors, eigendecompositions, velocities and counters, as tensors and numbers."""
        return {"factors": [list(f) if f is not None else None for f in self.factors],
                "eigens": [[list(e[0]), list(e[1])] if e is not None else None for e in self.eigens],
                "velocity": [v.clone() for v in self.velocity], "steps": self.steps, "stats_steps": self.stats_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.factors = [tuple(f) if f is not None else None for f in state["factors"]]  # type: ignore[misc]
        self.eigens = [(tuple(e[0]), tuple(e[1])) if e is not None else None  # type: ignore[misc]
                       for e in state["eigens"]]
        for v, saved in zip(self.velocity, state["velocity"]):
            v.copy_(saved)
        self.steps, self.stats_steps = int(state["steps"]), int(state["stats_steps"])

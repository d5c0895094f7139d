"""Adam over the stacked parameters of K learners, with a step count per learner.

``torch.optim.Adam`` is elementwise, so one Adam over the ``(2K, P)`` tensor is K independent Adams as long
as every learner steps together; with ``target_kl`` a learner may stop its epochs early, so the step count
(and the bias correction) is kept per row and a step can be restricted to some learners.  The arithmetic is
``torch.optim.adam._single_tensor_adam``'s (the CPU default), operation for operation:

``m ← lerp(m, g, 1 - β₁)``, ``v ← β₂ v + (1 - β₂) g²``, ``p ← p - (lr / (1 - β₁ᵗ)) m / (√v / √(1 - β₂ᵗ) + ε)``.
"""

from __future__ import annotations

import numpy as np
import torch as th

__all__ = ["StackedAdam"]


class StackedAdam:
    """Per-learner Adam over a ``(2K, P)`` parameter tensor (rows ``k`` and ``K + k`` are learner ``k``).

    :param params: the stacked parameters (updated in place, under ``no_grad``).
    :param eps: Adam's ε (SB3: 1e-5).
    :param betas: ``(β₁, β₂)``.
    """

    def __init__(self, params: th.Tensor, *, eps: float = 1e-5, betas: tuple[float, float] = (0.9, 0.999)) -> None:
        if params.ndim != 2 or params.shape[0] % 2:
            raise ValueError(f"params must have shape (2K, P), got {tuple(params.shape)}")
        self.params, self.eps, self.betas = params, float(eps), (float(betas[0]), float(betas[1]))
        self.exp_avg = th.zeros_like(params, requires_grad=False)
        self.exp_avg_sq = th.zeros_like(params, requires_grad=False)
        #: steps taken by each learner
        self.steps = np.zeros(params.shape[0] // 2, dtype=np.int64)

    def step(self, grad: th.Tensor, lr: float, learners: np.ndarray | None = None) -> None:
        """One Adam step of every learner (or of the learners in the bool mask ``learners``).

        :param grad: ``(2K, P)`` gradients (already clipped).
        :param lr: learning rate.
        :param learners: ``(K,)`` bool mask of the learners that step; ``None``: all.
        """
        if learners is None or learners.all():
            self.steps += 1
            if (self.steps == self.steps[0]).all():  # the common case: torch's own scalar arithmetic
                self._update_uniform(grad, int(self.steps[0]), lr)
            else:
                self._update(self.params, grad, self.exp_avg, self.exp_avg_sq, np.tile(self.steps, 2), lr)
            return
        if not learners.any():
            return
        self.steps[learners] += 1
        rows_np = np.flatnonzero(np.tile(learners, 2))
        rows = th.as_tensor(rows_np, device=self.params.device)
        p, m, v = self.params[rows], self.exp_avg[rows], self.exp_avg_sq[rows]
        self._update(p, grad[rows], m, v, np.tile(self.steps, 2)[rows_np], lr)
        with th.no_grad():
            self.params[rows] = p
        self.exp_avg[rows] = m
        self.exp_avg_sq[rows] = v

    def _update_uniform(self, g: th.Tensor, step: int, lr: float) -> None:
        beta1, beta2 = self.betas
        bias_correction1 = 1 - beta1**step
        bias_correction2 = 1 - beta2**step
        step_size = lr / bias_correction1
        bias_correction2_sqrt = bias_correction2**0.5
        with th.no_grad():
            self.exp_avg.lerp_(g, 1 - beta1)
            self.exp_avg_sq.mul_(beta2).addcmul_(g, g, value=1 - beta2)
            denom = (self.exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
            self.params.addcdiv_(self.exp_avg, denom, value=-step_size)

    def _update(self, p: th.Tensor, g: th.Tensor, m: th.Tensor, v: th.Tensor, steps: np.ndarray, lr: float) -> None:
        beta1, beta2 = self.betas
        # per-row scalars, in double as torch computes them from its python-float step, then float32
        bias_correction1 = 1 - beta1 ** steps.astype(np.float64)
        bias_correction2 = 1 - beta2 ** steps.astype(np.float64)
        neg_step_size = th.as_tensor(-(lr / bias_correction1), dtype=p.dtype, device=p.device)[:, None]
        bc2_sqrt = th.as_tensor(bias_correction2**0.5, dtype=p.dtype, device=p.device)[:, None]
        with th.no_grad():
            m.lerp_(g, 1 - beta1)
            v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
            denom = (v.sqrt() / bc2_sqrt).add_(self.eps)
            p.add_(neg_step_size * m / denom)  # addcdiv: self + value * t1 / t2

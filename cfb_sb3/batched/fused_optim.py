""":class:`~cfb_sb3.batched.optim.StackedAdam` with torch's fused Adam kernel for the common step of all learners.

A recurrent learner has ~54k parameters (two LSTMs of 64 units over a 132-wide trial observation), so at K = 15
the ``(2K, P)`` Adam state is ~26 MB, and six passes of ``_single_tensor_adam``'s arithmetic over it are a large
share of an update (timings: docs/costs.md).  ``torch._fused_adam_`` (what ``torch.optim.Adam(fused=True)``
calls) does the same update in one pass.  It computes the same formula with another operation order, so it is not
bit-identical to SB3's (non-fused) Adam: the difference is float32 rounding (the RecurrentPPO equivalence test,
``tests/test_batched_recurrent_ppo.py``, holds it to 1e-6 after Table 3's 30 epochs).  Steps that only some
learners take (``target_kl``) go through the parent's exact path.
"""

from __future__ import annotations

import torch as th

from cfb_sb3.batched.optim import StackedAdam

__all__ = ["FusedStackedAdam"]


class FusedStackedAdam(StackedAdam):
    """Per-learner Adam over a ``(2K, P)`` tensor; the all-learners step in one fused kernel.

    :param params: the stacked parameters (updated in place).
    :param eps: Adam's ε (SB3: 1e-5).
    :param betas: ``(β₁, β₂)``.
    """

    def __init__(self, params: th.Tensor, *, eps: float = 1e-5, betas: tuple[float, float] = (0.9, 0.999)) -> None:
        super().__init__(params, eps=eps, betas=betas)
        self._fused = hasattr(th, "_fused_adam_")

    def _update_uniform(self, g: th.Tensor, step: int, lr: float) -> None:
        if not self._fused:
            super()._update_uniform(g, step, lr)
            return
        beta1, beta2 = self.betas
        steps = [th.tensor(float(step), device=self.params.device)]
        with th.no_grad():
            th._fused_adam_(
                [self.params],
                [g],
                [self.exp_avg],
                [self.exp_avg_sq],
                [],
                steps,
                lr=float(lr),
                beta1=beta1,
                beta2=beta2,
                weight_decay=0.0,
                eps=self.eps,
                amsgrad=False,
                maximize=False,
            )

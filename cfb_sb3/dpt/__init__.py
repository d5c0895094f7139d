"""Decision-Pretrained Transformer (Lee et al., 2023) for the tabular worlds: Causal-DPT and DPT of paper Fig. 7 (j–l).

DPT is a transformer that maps a *query observation* and an *in-context dataset* of transitions
``(o, x, r, o')`` collected in one task to a distribution over actions.  It is pretrained by
supervised learning: the label of a query state is the optimal action of the task the context came
from.  Here every pretraining context comes from a model drawn from a source — a
:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` for Causal-DPT (the counterfactual bootstrap), the plug-in
:class:`~cfb_sb3.posterior.sampler.NaiveModel` for DPT — and the label is exact: the drawn model is planned
by backward induction (:func:`cfb_sb3.core.cmdp.q_values`, the same recursion as
:func:`~cfb_sb3.core.cmdp.plan_optimal_policy`), once per draw.

* :mod:`~cfb_sb3.dpt.algorithm`: the SB3-style learner (:class:`DPTLearner`: ``learn``, ``predict``, ``adapt``,
  ``save`` / ``load``);
* :mod:`~cfb_sb3.dpt.network`: the transformer (:class:`DPT`) and its zip format;
* :mod:`~cfb_sb3.dpt.context`: pretraining contexts and exact labels (:class:`ContextSampler`);
* :mod:`~cfb_sb3.dpt.training`: :func:`pretrain_dpt` (the learner in one call), :func:`dpt_accuracy`;
* :mod:`~cfb_sb3.dpt.deployment`: :func:`dpt_adapt`;
* :mod:`~cfb_sb3.dpt.batched_deployment`: :func:`dpt_adapt_batch` (many deployments at once, the same rows).
"""

from cfb_sb3.dpt.algorithm import DPTLearner
from cfb_sb3.dpt.batched_deployment import dpt_adapt_batch
from cfb_sb3.dpt.context import ContextSampler, optimal_action_sets
from cfb_sb3.dpt.deployment import dpt_adapt
from cfb_sb3.dpt.network import DPT
from cfb_sb3.dpt.training import dpt_accuracy, pretrain_dpt

__all__ = [
    "DPT",
    "ContextSampler",
    "DPTLearner",
    "dpt_accuracy",
    "dpt_adapt",
    "dpt_adapt_batch",
    "optimal_action_sets",
    "pretrain_dpt",
]

"""DPT pretraining (supervised, on :class:`~cfb_sb3.dpt.context.ContextSampler` batches) and its accuracy."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from cfb_sb3.core.sources import SourcesLike
from cfb_sb3.dpt.algorithm import DPTLearner
from cfb_sb3.dpt.context import ContextSampler
from cfb_sb3.dpt.network import DPT, positive_int

__all__ = ["dpt_accuracy", "pretrain_dpt"]


# ---------------------------------------------------------------------- meta-training
def pretrain_dpt(
    sources: SourcesLike,
    obs_tables: Sequence[np.ndarray],
    *,
    n_iterations: int = 2000,
    batch_size: int = 64,
    context_len: int = 128,
    max_steps: int = 512,
    gamma: float = 0.99,
    seed: int = 0,
    behaviour: str = "random",
    models_per_batch: int = 8,
    planning_horizon: int | None = None,
    task_weights: Sequence[float] | None = None,
    d_model: int = 64,
    n_layers: int = 2,
    n_heads: int = 2,
    learning_rate: float = 1e-3,
    weight_decay: float = 1e-4,
    model: DPT | None = None,
    torch_threads: int | None = 1,
    device: str = "cpu",
    verbose: int = 0,
    return_curve: bool = False,
) -> DPT | tuple[DPT, pd.DataFrame]:
    """Pretrain a :class:`DPT` on in-context datasets from models drawn from ``sources``.

    Causal-DPT passes the posterior samplers of :func:`cfb_sb3.posterior.sources.build_sources` (``variant="causal"``),
    DPT the naive models (``variant="naive"``).  Each iteration is one AdamW step on one
    :meth:`ContextSampler.sample` batch.  Deterministic given ``seed`` (and ``torch_threads``).

    This is :class:`~cfb_sb3.dpt.algorithm.DPTLearner` in one call: the same weights, tensor for tensor, as
    ``DPTLearner(sources, obs_tables, ...).learn(n_iterations).policy``.  The learner also continues a run,
    predicts, adapts, saves and loads.

    :param sources: one source per task (``sample(rng) -> TabularModel``) or a plain TabularModel per task.
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param n_iterations: gradient steps.
    :param batch_size: contexts per step.
    :param context_len: transitions per context (the deployment context length too).
    :param max_steps: episode limit of the context rollouts (Table 2: 512) and default planning horizon.
    :param gamma: discount of the optimal-action labels.
    :param seed: seed of the data stream and of the weight initialisation.
    :param behaviour: ``"random"`` or ``"mixed"`` context behaviour.
    :param models_per_batch: (task, model) draws per step, each planned once.
    :param planning_horizon: backward-induction horizon of the labels (default ``max_steps``).
    :param task_weights: task probabilities (default uniform).
    :param d_model: embedding width (ignored when ``model`` is given).
    :param n_layers: encoder layers (ignored when ``model`` is given).
    :param n_heads: attention heads (ignored when ``model`` is given).
    :param learning_rate: AdamW step size (ignored when ``model`` is given).
    :param weight_decay: AdamW weight decay (ignored when ``model`` is given).
    :param model: continue training this DPT instead of building a new one.
    :param torch_threads: torch CPU threads during training (restored afterwards); ``None`` leaves it.
    :param device: torch device of a new model.
    :param verbose: print a progress line (loss, accuracy, ETA) after the first iteration and about every 10% when > 0.
    :param return_curve: also return the per-iteration ``iteration, loss, accuracy, wall_time`` frame.
    :return: the trained DPT (and the curve).
    """
    n_iterations = positive_int("n_iterations", n_iterations)
    learner = DPTLearner(
        sources,
        obs_tables,
        batch_size=batch_size,
        context_len=context_len,
        max_steps=max_steps,
        gamma=gamma,
        seed=seed,
        behaviour=behaviour,
        models_per_batch=models_per_batch,
        planning_horizon=planning_horizon,
        task_weights=task_weights,
        d_model=d_model,
        n_layers=n_layers,
        n_heads=n_heads,
        learning_rate=learning_rate,
        weight_decay=weight_decay,
        torch_threads=torch_threads,
        device=device,
        verbose=verbose,
        _init_setup_model=model is None,
    )
    if model is not None:  # continue training it; the first iteration checks that it fits the sources
        learner.policy = model
    start = len(learner.policy.history)
    learner.learn(n_iterations)
    curve = pd.DataFrame(learner.policy.history[start:], columns=["iteration", "loss", "accuracy", "wall_time"])
    return (learner.policy, curve) if return_curve else learner.policy


def dpt_accuracy(
    model: DPT,
    sources: SourcesLike,
    obs_tables: Sequence[np.ndarray],
    *,
    n_context: int,
    n_batches: int = 4,
    batch_size: int = 256,
    max_steps: int = 512,
    gamma: float = 0.99,
    behaviour: str = "random",
    seed: int = 0,
) -> dict[str, float]:
    """Held-out label accuracy of ``model`` with contexts of exactly ``n_context`` transitions.

    :param model: the DPT.
    :param sources: as :func:`pretrain_dpt`.
    :param obs_tables: as :func:`pretrain_dpt`.
    :param n_context: transitions kept per context (0 = empty context).
    :param n_batches: batches drawn.
    :param batch_size: contexts per batch (one model draw per 8 contexts).
    :param max_steps: rollout episode limit and planning horizon.
    :param gamma: label discount.
    :param behaviour: context behaviour.
    :param seed: seed of the evaluation stream.
    :return: ``accuracy`` (argmax is optimal), ``prob_optimal`` (mean probability on optimal actions),
        ``max_prob`` (mean largest action probability) and ``chance`` (the accuracy of a uniform guess at the
        same queries: the mean share of optimal actions, above ``1 / n_actions`` where actions tie).
    """
    sampler = ContextSampler(
        sources, obs_tables, context_len=model.context_len, max_steps=max_steps, gamma=gamma, behaviour=behaviour
    )
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 11]))
    acc, p_opt, p_max, chance = [], [], [], []
    for _ in range(positive_int("n_batches", n_batches)):
        batch = sampler.sample(
            batch_size, rng, models_per_batch=max(1, batch_size // 8), n_context=n_context, device=model.device
        )
        probs = model.action_probs(batch)
        opt = batch["labels"] > 0
        acc.append(opt.gather(1, probs.argmax(1, keepdim=True)).float().mean().item())
        p_opt.append((probs * opt).sum(1).mean().item())
        p_max.append(probs.max(1).values.mean().item())
        chance.append(opt.float().mean().item())
    return dict(
        accuracy=float(np.mean(acc)),
        prob_optimal=float(np.mean(p_opt)),
        max_prob=float(np.mean(p_max)),
        chance=float(np.mean(chance)),
    )

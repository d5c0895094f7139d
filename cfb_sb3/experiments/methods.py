"""The methods of the paper's comparison (Fig. 1b, Fig. 7) as runner plug-ins.

Each :class:`Method` knows how to meta-train (from the confounded demonstrations of the family's
source tasks) and how to adapt on one target task.  "Causal" variants train in worlds drawn from
the counterfactual bootstrap's posterior (:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` over Manski
bounds, Eqs 5–8, with the grids' local successor support); "naive" variants train in the plug-in
model of the same data (:class:`~cfb_sb3.posterior.sampler.NaiveModel`); "oracle" variants train in the true
interventional models of the source tasks (the ceiling of a learner that could intervene there);
``ppo`` starts from scratch.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from functools import partial
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import pandas as pd

from cfb_sb3.experiments.method_names import METHOD_NAMES
from cfb_sb3.experiments.spec import ExperimentSpec

if TYPE_CHECKING:
    from windy_minigrid import WindyMiniGridEnv

    from cfb_sb3.batched.checkpoint import BatchCheckpoint

__all__ = [
    "METHODS",
    "Method",
    "adapt_dpt",
    "adapt_dpt_batch",
    "adapt_ppo",
    "adapt_ppo_batch",
    "adapt_rl2",
    "adapt_rl2_batch",
    "meta_train_dpt",
    "meta_train_maml",
    "meta_train_pretrained_ppo",
    "meta_train_rl2",
]

#: RL²'s inner episode limit (Table 3) and inner episodes per trial
RL2_MAX_STEPS = 128
RL2_EPISODES_PER_TRIAL = 2
#: DPT's in-context dataset length
DPT_CONTEXT = 64


def _sources(spec: ExperimentSpec, variant: str, seed: int, **kwargs: Any):
    from cfb_sb3.posterior.sources import build_sources

    if variant in ("causal", "causal_mean"):
        kwargs = {**spec.bounds_kwargs(), **kwargs}
    env_kwargs = spec.env_kwargs()
    return build_sources(
        spec.env_id,
        variant=variant,
        n_episodes=spec.n_demo_episodes,
        seed=seed,
        confounding=env_kwargs.pop("confounding"),
        env_kwargs=env_kwargs,
        **kwargs,
    )


def _kwargs(spec: ExperimentSpec, name: str) -> dict[str, Any]:
    """Per-method overrides from the spec (``n_iterations`` there overrides ``meta_iterations``)."""
    return dict(spec.method_kwargs.get(name, {}))


# ----------------------------------------------------------------------------- meta-training
# Each is ``(spec, seed, path, *, variant, name) -> None``; the registry binds ``variant`` and ``name`` with
# functools.partial, so "go to definition" on a method's meta-training lands here.
#: the keywords of a pretrained-PPO method that its batched meta-training takes (pretrain_ppo's others, e.g.
#: ``draw="episode"``, ``lazy``, ``resample``, are the SB3 path's own)
_BATCHED_PRETRAIN_KEYS = (
    "draw",
    "meta_batch_size",
    "max_steps",
    "n_envs",
    "n_steps",
    "policy_kwargs",
    "ppo_kwargs",
    "task_weights",
    "success",
    "torch_threads",
    "verbose",
)


def _check_batched_keys(name: str, kwargs: dict[str, Any], allowed: Sequence[str]) -> None:
    """A method's keywords that its batched meta-training does not take: a ``ValueError`` naming them."""
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(
            f"{name}: engine: batched does not take {unknown} (it takes {list(allowed)}); use the SB3 engine for them"
        )


def meta_train_pretrained_ppo(spec: ExperimentSpec, seed: int, path: Path, *, variant: str, name: str) -> None:
    """Algorithm 2: PPO in the source worlds of ``variant`` (:func:`cfb_sb3.pretrained_ppo.pretrain_ppo`; a method's
    ``engine: batched`` keyword pretrains on the batched engine)."""
    from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

    sources, obs_tables = _sources(spec, variant, seed)
    kwargs = _kwargs(spec, name)
    n_iterations = kwargs.pop("n_iterations", spec.meta_iterations)
    engine = kwargs.pop("engine", "sb3")
    if engine == "batched":  # Algorithm 2 as written on the batched engine (cfb_sb3.batched.pretraining)
        from cfb_sb3.batched.pretraining import pretrain_ppo_batch

        _check_batched_keys(name, kwargs, _BATCHED_PRETRAIN_KEYS)
        models, _ = pretrain_ppo_batch([sources], [obs_tables], [seed], n_iterations=n_iterations, **kwargs)
        model = models[0]
    elif engine == "sb3":
        model = pretrain_ppo(sources, obs_tables, n_iterations=n_iterations, seed=seed, **kwargs)
    else:
        raise ValueError(f"{name}: unknown engine {engine!r}; expected 'sb3' or 'batched'")
    _save(model, path)


def meta_train_maml(spec: ExperimentSpec, seed: int, path: Path, *, variant: str, name: str) -> None:
    """Algorithm 1: :class:`cfb_sb3.maml.MAML` over the source worlds of ``variant``."""
    from cfb_sb3.maml import MAML

    sources, obs_tables = _sources(spec, variant, seed)
    # Table 1's batch 128 read as 4 rollout rows x 128 frames, as in zoo_configs/maml.yml
    kwargs = {"n_envs": 4, **_kwargs(spec, name)}
    n_iterations = kwargs.pop("n_iterations", spec.meta_iterations)
    model = MAML("MlpPolicy", sources, obs_tables, seed=seed, **kwargs)
    model.learn(n_iterations)
    _save(model, path)


def meta_train_rl2(spec: ExperimentSpec, seed: int, path: Path, *, variant: str, name: str) -> None:
    """Algorithm 3: :class:`cfb_sb3.rl2.RL2` (RecurrentPPO over trials) in the source worlds of ``variant`` (a
    method's ``engine: batched`` keyword: :func:`cfb_sb3.batched.rl2_meta_training.meta_train_rl2_batch`)."""
    from cfb_sb3.rl2 import RL2

    sources, obs_tables = _sources(spec, variant, seed, max_steps=RL2_MAX_STEPS)
    kwargs = {"episodes_per_trial": RL2_EPISODES_PER_TRIAL, "max_steps": RL2_MAX_STEPS, **_kwargs(spec, name)}
    n_iterations = kwargs.pop("n_iterations", spec.meta_iterations)
    engine = kwargs.pop("engine", "sb3")
    if engine == "batched":  # Algorithm 3 as written on the batched engine (cfb_sb3.batched.rl2_meta_training)
        from cfb_sb3.batched.rl2_meta_training import meta_train_rl2_batch

        model = meta_train_rl2_batch([sources], [obs_tables], [seed], n_iterations, **kwargs)[0]
    elif engine == "sb3":
        model = RL2(sources, obs_tables, seed=seed, **kwargs)
        model.learn(n_iterations)
    else:
        raise ValueError(f"{name}: unknown engine {engine!r}; expected 'sb3' or 'batched'")
    _save(model, path)


def meta_train_dpt(spec: ExperimentSpec, seed: int, path: Path, *, variant: str, name: str) -> None:
    """DPT pretrained on contexts from the source worlds of ``variant`` (:func:`cfb_sb3.dpt.pretrain_dpt`)."""
    from cfb_sb3.dpt import pretrain_dpt

    sources, obs_tables = _sources(spec, variant, seed)
    kwargs = {"batch_size": 64, "context_len": DPT_CONTEXT, **_kwargs(spec, name)}
    n_iterations = kwargs.pop("n_iterations", spec.meta_iterations)
    model = pretrain_dpt(sources, obs_tables, n_iterations=n_iterations, seed=seed, **kwargs)
    _save(model, path)


def _save(model: Any, path: Path) -> None:
    """Save through a temporary name so that a crash never leaves a half-written meta-initialisation."""
    tmp = path.with_name(f".{path.stem}.partial.zip")
    model.save(str(tmp))
    tmp.replace(path)


# ----------------------------------------------------------------------------- adaptation
def _adapt_arguments(spec: ExperimentSpec, init: Path | None, task: int, seed: int, method: str) -> dict[str, Any]:
    """What every adaptation run shares: the target task, the budget, the labels, the overrides."""
    return {
        "init": None if init is None else str(init),
        "env_id": spec.env_id,
        "task": task,
        "domain": "target",
        "seed": seed,
        "n_iterations": spec.adaptation_iterations,
        "n_steps": spec.n_steps,
        "method": method,
        **_kwargs(spec, f"{method}_adaptation"),
    }


def adapt_ppo(spec: ExperimentSpec, init: Path | None, task: int, seed: int, method: str) -> pd.DataFrame:
    from cfb_sb3.common.adaptation import adapt

    return adapt(**_adapt_arguments(spec, init, task, seed, method), env_kwargs=spec.env_kwargs())


#: keys of a method's ``<method>_adaptation`` overrides that the batched engine takes
_BATCH_KEYS = ("ppo_kwargs", "policy_kwargs", "n_envs", "device", "torch_threads", "verbose", "log_interval")


def _batch_arguments(
    spec: ExperimentSpec, runs: Sequence[tuple[Path | None, int, int]], method: str, allowed: Sequence[str], engine: str
) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """What every batched adaptation call shares: the runs as parallel lists, the budget, the overrides (checked)."""
    overrides = _kwargs(spec, f"{method}_adaptation")
    unsupported = sorted(set(overrides) - set(allowed))
    if unsupported:
        raise ValueError(
            f"{method}_adaptation sets {unsupported}, which the batched {engine} does not take "
            f"(it takes {list(allowed)}); use engine: sb3 for this method"
        )
    runs_lists = (
        [None if init is None else str(init) for init, _, _ in runs],
        spec.env_id,
        [task for _, task, _ in runs],
        [seed for _, _, seed in runs],
        spec.adaptation_iterations,
    )
    shared = {"domain": "target", "n_steps": spec.n_steps, "methods": [method] * len(runs), "env_kwargs": spec.env_kwargs()}
    return runs_lists, {**shared, **overrides}


def adapt_ppo_batch(
    spec: ExperimentSpec,
    runs: Sequence[tuple[Path | None, int, int]],
    method: str,
    checkpoint: BatchCheckpoint | None = None,
) -> list[pd.DataFrame]:
    """The PPO adaptation runs ``(init, task, seed)`` of one method at once (``engine: batched``).

    :param checkpoint: the batch's checkpoint (:mod:`cfb_sb3.batched.checkpoint`): saved to, resumed from.
    """
    from cfb_sb3.batched import adapt_batch

    args, kwargs = _batch_arguments(spec, runs, method, _BATCH_KEYS, "engine")
    return adapt_batch(*args, checkpoint=checkpoint, **kwargs)


#: keys of an RL² method's ``<method>_adaptation`` overrides that the batched RecurrentPPO takes (``sequence_lstm``
#: only changes how sb3-contrib runs the same maths, so the batched engine ignores it)
_RL2_BATCH_KEYS = ("ppo_kwargs", "policy_kwargs", "device", "torch_threads", "verbose", "log_interval", "sequence_lstm")


def adapt_rl2_batch(
    spec: ExperimentSpec,
    runs: Sequence[tuple[Path | None, int, int]],
    method: str,
    checkpoint: BatchCheckpoint | None = None,
) -> list[pd.DataFrame]:
    """The RL² adaptation runs ``(init, task, seed)`` of one method at once (``engine: batched``).

    :param checkpoint: the batch's checkpoint (:mod:`cfb_sb3.batched.checkpoint`): saved to, resumed from.
    """
    from cfb_sb3.batched import adapt_rl2_batch as batched_rl2

    args, kwargs = _batch_arguments(spec, runs, method, _RL2_BATCH_KEYS, "RecurrentPPO")
    kwargs.pop("sequence_lstm", None)
    return batched_rl2(
        *args, episodes_per_trial=RL2_EPISODES_PER_TRIAL, max_steps=RL2_MAX_STEPS, checkpoint=checkpoint, **kwargs
    )


def adapt_rl2(spec: ExperimentSpec, init: Path | None, task: int, seed: int, method: str) -> pd.DataFrame:
    import gymnasium as gym

    from cfb_sb3.common.adaptation import adapt
    from cfb_sb3.rl2 import InnerEpisodeCallback, make_rl2_adaptation_env

    target = gym.make(spec.env_id, task=task, domain="target", max_steps=RL2_MAX_STEPS, **spec.env_kwargs())
    cmdp = cast("WindyMiniGridEnv", target.unwrapped).to_cmdp(with_demonstrator=False)
    env = make_rl2_adaptation_env(cmdp, episodes_per_trial=RL2_EPISODES_PER_TRIAL, max_steps=RL2_MAX_STEPS)
    inner = InnerEpisodeCallback()
    curve = adapt(**_adapt_arguments(spec, init, task, seed, method), algo="recurrent_ppo", env=env, callback=inner)
    # SB3's Monitor sees whole trials; the curve reports the inner episodes (comparable with the others)
    history = pd.DataFrame(inner.history)
    n = len(curve)
    curve = curve.copy()
    curve["ep_rew_mean"] = history["inner_ep_rew_mean"].to_numpy()[:n]
    curve["ep_len_mean"] = history["inner_ep_len_mean"].to_numpy()[:n]
    if "inner_success_rate" in history:
        curve["success_rate"] = history["inner_success_rate"].to_numpy()[:n]
    return curve


def adapt_dpt(spec: ExperimentSpec, init: Path | None, task: int, seed: int, method: str) -> pd.DataFrame:
    from cfb_sb3.dpt import dpt_adapt

    if init is None:
        raise ValueError("DPT adapts in context and needs a pretrained model")
    args = _adapt_arguments(spec, init, task, seed, method)
    model = args.pop("init")
    env_kwargs = spec.env_kwargs()
    return dpt_adapt(model, confounding=env_kwargs.pop("confounding"), env_kwargs=env_kwargs or None, **args)


#: keys of a DPT method's ``<method>_adaptation`` overrides that the batched deployment takes (dpt_adapt's own)
_DPT_BATCH_KEYS = ("n_envs", "greedy", "torch_threads")


def adapt_dpt_batch(
    spec: ExperimentSpec,
    runs: Sequence[tuple[Path | None, int, int]],
    method: str,
    checkpoint: BatchCheckpoint | None = None,
) -> list[pd.DataFrame]:
    """The DPT deployments ``(init, task, seed)`` of one method at once (``engine: batched``): the worlds stepped
    together, one forward pass per step for the runs that share a model
    (:func:`~cfb_sb3.dpt.batched_deployment.dpt_adapt_batch`; each run's curve is that of :func:`adapt_dpt`).

    :param checkpoint: the batch's checkpoint (:mod:`cfb_sb3.batched.checkpoint`): saved to, resumed from.
    """
    from cfb_sb3.dpt.batched_deployment import dpt_adapt_batch

    if any(init is None for init, _, _ in runs):
        raise ValueError("DPT adapts in context and needs a pretrained model")
    args, kwargs = _batch_arguments(spec, runs, method, _DPT_BATCH_KEYS, "DPT deployment")
    env_kwargs = dict(kwargs.pop("env_kwargs"))
    confounding = env_kwargs.pop("confounding")
    return dpt_adapt_batch(*args, confounding=confounding, env_kwargs=env_kwargs or None, checkpoint=checkpoint, **kwargs)


@dataclass(frozen=True)
class Method:
    """A row of the comparison.

    :param name: identifier used in specs, file names and CSVs.
    :param label: legend label.
    :param meta_train: ``(spec, seed, path) -> None`` writing the meta-initialisation (None: no meta-training).
    :param adapt_fn: ``(spec, init_path, task, seed, method) -> learning curve``.
    :param adapt_batch_fn: ``(spec, [(init_path, task, seed), ...], method) -> learning curves``: the batched
        engine's version of ``adapt_fn`` (None: the method's runs go one by one whatever the engine); one that
        also takes ``checkpoint=`` (a :class:`~cfb_sb3.batched.checkpoint.BatchCheckpoint`) saves and resumes its
        batch there (:attr:`checkpoints`).
    """

    name: str
    label: str
    meta_train_fn: Callable[[ExperimentSpec, int, Path], None] | None
    adapt_fn: Callable[[ExperimentSpec, Path | None, int, int, str], pd.DataFrame]
    adapt_batch_fn: Callable[[ExperimentSpec, Sequence[tuple[Path | None, int, int]], str], list[pd.DataFrame]] | None = None
    #: relative cost of one iteration (schedules the slow jobs first)
    cost: float = 1.0

    @property
    def needs_meta_training(self) -> bool:
        return self.meta_train_fn is not None

    def meta_train(self, spec: ExperimentSpec, seed: int, path: Path) -> None:
        if self.meta_train_fn is None:
            raise ValueError(f"method {self.name!r} has no meta-training stage")
        self.meta_train_fn(spec, seed, path)

    def adapt(self, spec: ExperimentSpec, init: Path | None, task: int, seed: int) -> pd.DataFrame:
        return self.adapt_fn(spec, init, task, seed, self.name)

    def batches_on(self, spec: ExperimentSpec) -> bool:
        """Whether ``spec``'s adaptation runs of this method go through the batched engine."""
        return spec.engine == "batched" and self.adapt_batch_fn is not None

    @property
    def checkpoints(self) -> bool:
        """Whether the method's batched adaptation takes ``checkpoint=`` (saves and resumes a batch)."""
        if self.adapt_batch_fn is None:
            return False
        return "checkpoint" in inspect.signature(self.adapt_batch_fn).parameters

    def adapt_many(
        self,
        spec: ExperimentSpec,
        runs: Sequence[tuple[Path | None, int, int]],
        checkpoint: BatchCheckpoint | None = None,
    ) -> list[pd.DataFrame]:
        """Learning curves of several runs ``(init, task, seed)``: batched where the engine allows, else one by one.

        :param checkpoint: the batch's checkpoint, for runs that batch on a method that :attr:`checkpoints`.
        :raises ValueError: given a checkpoint it would not use.
        """
        if checkpoint is not None and not (self.batches_on(spec) and self.checkpoints):
            where = "its batched adaptation takes none" if self.batches_on(spec) else f"it does not batch on {spec.engine!r}"
            raise ValueError(f"method {self.name!r} got a batch checkpoint ({checkpoint.path}), but {where}")
        if self.batches_on(spec):
            assert self.adapt_batch_fn is not None
            if checkpoint is None:
                return self.adapt_batch_fn(spec, runs, self.name)
            with_checkpoint = cast(Callable[..., list[pd.DataFrame]], self.adapt_batch_fn)
            return with_checkpoint(spec, runs, self.name, checkpoint=checkpoint)
        return [self.adapt(spec, init, task, seed) for init, task, seed in runs]


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("ppo", "PPO (from scratch)", None, adapt_ppo, adapt_ppo_batch),
        Method(
            "pretrained_ppo",
            "Pretrained PPO",
            partial(meta_train_pretrained_ppo, variant="naive", name="pretrained_ppo"),
            adapt_ppo,
            adapt_ppo_batch,
        ),
        Method(
            "causal_pretrained_ppo",
            "Causal pretrained PPO",
            partial(meta_train_pretrained_ppo, variant="causal", name="causal_pretrained_ppo"),
            adapt_ppo,
            adapt_ppo_batch,
        ),
        Method(
            "oracle_pretrained_ppo",
            "Oracle pretrained PPO",
            partial(meta_train_pretrained_ppo, variant="oracle", name="oracle_pretrained_ppo"),
            adapt_ppo,
            adapt_ppo_batch,
        ),
        # an ablation, not the paper's Algorithm 2: PPO in the posterior mean model (results/pretrain-ablation)
        Method(
            "causal_mean_pretrained_ppo",
            "Causal-mean pretrained PPO",
            partial(meta_train_pretrained_ppo, variant="causal_mean", name="causal_mean_pretrained_ppo"),
            adapt_ppo,
            adapt_ppo_batch,
        ),
        Method("maml", "MAML", partial(meta_train_maml, variant="naive", name="maml"), adapt_ppo, adapt_ppo_batch),
        Method(
            "causal_maml",
            "Causal-MAML",
            partial(meta_train_maml, variant="causal", name="causal_maml"),
            adapt_ppo,
            adapt_ppo_batch,
        ),
        Method(
            "oracle_maml",
            "Oracle MAML",
            partial(meta_train_maml, variant="oracle", name="oracle_maml"),
            adapt_ppo,
            adapt_ppo_batch,
        ),
        Method("rl2", "RL²", partial(meta_train_rl2, variant="naive", name="rl2"), adapt_rl2, adapt_rl2_batch, cost=6.0),
        Method(
            "causal_rl2",
            "Causal-RL²",
            partial(meta_train_rl2, variant="causal", name="causal_rl2"),
            adapt_rl2,
            adapt_rl2_batch,
            cost=6.0,
        ),
        Method("dpt", "DPT", partial(meta_train_dpt, variant="naive", name="dpt"), adapt_dpt, adapt_dpt_batch, cost=2.0),
        Method(
            "causal_dpt",
            "Causal-DPT",
            partial(meta_train_dpt, variant="causal", name="causal_dpt"),
            adapt_dpt,
            adapt_dpt_batch,
            cost=2.0,
        ),
        Method(
            "oracle_dpt",
            "Oracle-DPT",
            partial(meta_train_dpt, variant="oracle", name="oracle_dpt"),
            adapt_dpt,
            adapt_dpt_batch,
            cost=2.0,
        ),
    )
}
if tuple(METHODS) != METHOD_NAMES:  # pragma: no cover - a programming error, caught by the tests on import
    raise RuntimeError(f"METHODS {list(METHODS)} and METHOD_NAMES {list(METHOD_NAMES)} disagree")

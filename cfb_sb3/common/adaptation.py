"""Few-shot adaptation: SB3 PPO (or RecurrentPPO) from a meta-initialisation on one target task.

The evaluation protocol of paper §4 and appendix D: starting from a meta-learned policy (or from a
random initialisation, the "PPO" reference row), run PPO on one target-domain task with its *true*
dynamics (the wind hidden) and record the learning curve, one row per iteration of ``n_steps`` frames
(512 in Tables 1–3; 4,000 iterations).

Backends
--------
``backend="tabular"`` (default) compiles the task once per process
(:func:`cfb_sb3.windy.tasks.compile_task`) and steps it in :class:`cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv`: the
structural model ``u ~ P(u | s)``, ``s' = f_S(s, x, u)``, ``y = f_Y(s, x, u)``, i.e. exactly the MiniGrid
env's dynamics, with the same observations, but without MiniGrid's per-step Python cost.
``backend="minigrid"`` steps the MiniGrid env itself (``DummyVecEnv`` over ``Monitor``).

Learning curve
--------------
One row per PPO iteration (recorded in ``_on_rollout_end``, before that iteration's gradient update):

========================  ========  ===============================================================
column                    dtype     meaning
========================  ========  ===============================================================
``iteration``             int64     1, 2, ... (PPO rollouts collected so far)
``timesteps``             int64     environment frames so far (``iteration * n_steps * n_envs``)
``ep_rew_mean``           float64   mean undiscounted return of the episodes that *ended* in this
                                    iteration; NaN if none ended
``ep_len_mean``           float64   their mean length; NaN if none ended
``success_rate``          float64   fraction of them that reached the task's goal; NaN if none
                                    ended (or the env reports no success)
``n_episodes``            int64     how many episodes ended in this iteration
``wall_time``             float64   seconds since the start of ``learn()`` (the only column that is
                                    not reproducible)
``method``                string    the label passed as ``method``
``env_id``                string    the Gymnasium id
``task``                  int64     the task index in ``domain``'s task list
``seed``                  int64     the seed
========================  ========  ===============================================================

Per-iteration means (not SB3's 100-episode ``ep_info_buffer`` window) keep the rows independent: a
curve can be smoothed afterwards, but not un-smoothed.  With the same arguments and seed the returned
frame is identical bit for bit except ``wall_time`` (everything is seeded through SB3's ``seed=`` and
torch runs with a fixed number of CPU threads).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeAlias, cast, overload

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from cfb_sb3.common.curves import CURVE_COLUMNS, LearningCurveCallback
from cfb_sb3.common.curves import check_positive as _check_positive
from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS, TABLE3_POLICY_KWARGS, TABLE3_PPO_KWARGS

__all__ = [
    "CURVE_COLUMNS",
    "LearningCurveCallback",
    "MetaInit",
    "adapt",
    "adapt_many",
    "default_method_label",
    "load_init",
    "make_adaptation_env",
]

#: a meta-initialisation: ``None`` (random), a policy ``state_dict``, an SB3 policy or model, or a saved zip's path
MetaInit: TypeAlias = BaseAlgorithm | BasePolicy | Mapping[str, th.Tensor] | str | os.PathLike | None

_ALGOS = ("ppo", "recurrent_ppo")
_BACKENDS = ("tabular", "minigrid")
#: policy_kwargs keys compared between a meta-initialisation and the adapting policy
_ARCH_KEYS = ("activation_fn", "features_extractor_class", "share_features_extractor", "lstm_hidden_size", "shared_lstm")


# ---------------------------------------------------------------------- environments
class _SuccessInfo(gym.Wrapper):
    """Copy the Windy envs' ``info["success"]`` to SB3's ``info["is_success"]`` at episode end."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info["is_success"] = bool(info.get("success", False))
        return obs, reward, terminated, truncated, info


def make_adaptation_env(
    env_id: str,
    task: int,
    *,
    domain: str = "target",
    n_envs: int = 1,
    backend: str = "tabular",
    seed: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> VecEnv:
    """The VecEnv that :func:`adapt` trains in: one task with its true dynamics, the wind hidden.

    :param env_id: a registered Windy MiniGrid id, e.g. ``"WindyPickUpKey-v0"``.
    :param task: index into the domain's task list.
    :param domain: ``"target"`` (default) or ``"source"``.
    :param n_envs: number of parallel copies.
    :param backend: ``"tabular"`` (:class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` over the compiled task) or
        ``"minigrid"`` (``DummyVecEnv`` of ``Monitor``-wrapped MiniGrid envs).
    :param seed: seed of the env's random stream (SB3 reseeds it from the algorithm's ``seed``).
    :param env_kwargs: further keyword arguments of the env constructor (``confounding``, ``max_steps``, ...).
    """
    if backend not in _BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {list(_BACKENDS)}")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    env_kwargs = dict(env_kwargs or {})
    for key in ("task", "domain"):
        if key in env_kwargs:
            raise ValueError(f"pass {key!r} as adapt()'s own argument, not in env_kwargs (got {env_kwargs[key]!r})")
    if backend == "tabular":
        from cfb_sb3.windy.tasks import compile_task
        from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv

        cmdp = compile_task(env_id, task, domain=domain, **env_kwargs)
        return TabularVecEnv(cmdp, n_envs, seed=seed, obs_table=cmdp.obs_table, max_steps=int(cmdp.horizon))

    def make() -> gym.Env:
        return Monitor(_SuccessInfo(gym.make(env_id, task=task, domain=domain, **env_kwargs)))

    venv = DummyVecEnv([make for _ in range(int(n_envs))])
    if seed is not None:
        venv.seed(seed)
    return venv


# ---------------------------------------------------------------------- meta-initialisations
def _arch_of(policy: BasePolicy) -> dict[str, Any]:
    params = policy._get_constructor_parameters()
    keys = ("net_arch", *_ARCH_KEYS, "features_extractor_kwargs")
    arch = {k: params[k] for k in keys if k in params}
    lstm = getattr(policy, "lstm_actor", None)
    if lstm is not None:  # sb3-contrib's recurrent policies do not record their LSTM arguments
        arch.update(
            lstm_hidden_size=int(lstm.hidden_size),
            n_lstm_layers=int(lstm.num_layers),
            shared_lstm=bool(policy.shared_lstm),
            enable_critic_lstm=bool(policy.enable_critic_lstm),
        )
    return arch


def load_init(init: MetaInit) -> tuple[dict[str, th.Tensor] | None, dict[str, Any] | None, str | None]:
    """Resolve a meta-initialisation to ``(state_dict, policy_kwargs or None, policy class name or None)``.

    :param init: ``None`` (random initialisation), a policy ``state_dict`` (mapping of tensors), an SB3
        policy (``ActorCriticPolicy``, sb3-contrib ``RecurrentActorCriticPolicy``), an SB3 model, or the
        path of a zip written by ``model.save()``.
    """
    if init is None:
        return None, None, None
    if isinstance(init, BaseAlgorithm):
        return _cpu_state(init.policy.state_dict()), _arch_of(init.policy), type(init.policy).__name__
    if isinstance(init, BasePolicy):
        return _cpu_state(init.state_dict()), _arch_of(init), type(init).__name__
    if isinstance(init, str | os.PathLike):
        path = Path(init)
        if not path.exists() and path.with_suffix(".zip").exists():
            path = path.with_suffix(".zip")
        if not path.is_file():
            raise ValueError(f"meta-initialisation file {str(init)!r} does not exist")
        try:
            data, params, _ = load_from_zip_file(path, device="cpu")
        except Exception as exc:  # a truncated or corrupt zip: zipfile, pickle and torch raise their own kinds
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise ValueError(
                f"meta-initialisation {str(path)!r} is not a readable SB3 model zip ({type(exc).__name__}: {first})"
            ) from exc
        if "policy" not in params:
            raise ValueError(f"{str(path)!r} holds no 'policy' parameters (found {sorted(params)}); is it an SB3 model zip?")
        data = data or {}
        kwargs = data.get("policy_kwargs")
        policy_class = data.get("policy_class")
        name = getattr(policy_class, "__name__", None)
        # a state_dict (SB3 annotates the entries of params as tensors)
        policy_state = cast(Mapping[str, th.Tensor], params["policy"])
        return _cpu_state(policy_state), (dict(kwargs) if kwargs is not None else None), name
    if isinstance(init, Mapping):
        bad = [k for k, v in init.items() if not isinstance(v, th.Tensor)]
        if bad:
            raise ValueError(f"a state_dict must map names to tensors; {bad[:3]} are not tensors")
        return _cpu_state(init), None, None
    raise ValueError(f"init must be None, a state_dict, an SB3 policy or model, or a zip path; got {type(init).__name__}")


def _cpu_state(state: Mapping[str, th.Tensor]) -> dict[str, th.Tensor]:
    return {k: v.detach().to("cpu").clone() for k, v in state.items()}


def _check_compatible(state: Mapping[str, th.Tensor], policy: BasePolicy, init_kwargs: Mapping[str, Any] | None) -> None:
    """Raise ``ValueError`` naming the first architecture mismatch between ``state`` and ``policy``."""
    target = policy.state_dict()
    missing = sorted(set(target) - set(state))
    unexpected = sorted(set(state) - set(target))
    if missing or unexpected:
        raise ValueError(
            f"meta-initialisation does not match the {type(policy).__name__} architecture: "
            f"missing parameters {missing[:4]}{' ...' if len(missing) > 4 else ''}, "
            f"unexpected parameters {unexpected[:4]}{' ...' if len(unexpected) > 4 else ''}"
        )
    for key, value in target.items():
        if tuple(state[key].shape) != tuple(value.shape):
            raise ValueError(
                f"meta-initialisation parameter {key!r} has shape {tuple(state[key].shape)}, "
                f"but the adapting policy expects {tuple(value.shape)} (check net_arch and the observation size)"
            )
    if init_kwargs:
        mine = _arch_of(policy)
        for key in _ARCH_KEYS:
            if key in init_kwargs and key in mine and init_kwargs[key] != mine[key]:
                raise ValueError(
                    f"meta-initialisation was built with {key}={init_kwargs[key]!r}, "
                    f"but the adapting policy has {key}={mine[key]!r}"
                )


# ---------------------------------------------------------------------- adaptation
def _check_choice(name: str, value: object, choices: Iterable[str]) -> None:
    choices = list(choices)
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; expected one of {choices}")


def build_model(
    env: VecEnv,
    *,
    algo: str = "ppo",
    seed: int = 0,
    ppo_kwargs: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
    verbose: int = 0,
    sequence_lstm: bool = False,
) -> BaseAlgorithm:
    """An SB3 ``PPO`` (``algo="ppo"``) or sb3-contrib ``RecurrentPPO`` with Table 2 / 3 defaults.

    :param env: the VecEnv to learn in.
    :param algo: ``"ppo"`` or ``"recurrent_ppo"``.
    :param seed: seed of SB3's ``set_random_seed`` (python, numpy, torch, the env and the action space).
    :param ppo_kwargs: overrides of :data:`~cfb_sb3.common.policies.TABLE2_PPO_KWARGS` (or ``TABLE3_PPO_KWARGS``).
    :param policy_kwargs: policy architecture (default ``TABLE2_POLICY_KWARGS`` / ``TABLE3_POLICY_KWARGS``).
    :param sequence_lstm: ``recurrent_ppo`` only: one LSTM call per minibatch sequence
        (:mod:`cfb_sb3.rl2.sequence`; faster, same maths, other float rounding of the gradients).
    """
    _check_choice("algo", algo, _ALGOS)
    if not isinstance(sequence_lstm, bool):
        raise ValueError(f"sequence_lstm must be True or False, got {sequence_lstm!r}")
    if sequence_lstm and algo != "recurrent_ppo":
        raise ValueError(f"sequence_lstm applies to algo='recurrent_ppo' (an LSTM policy), got algo={algo!r}")
    ppo_kwargs = dict(ppo_kwargs or {})
    for key in ("seed", "policy_kwargs", "env", "policy"):
        if key in ppo_kwargs:
            raise ValueError(f"ppo_kwargs may not set {key!r} (got {ppo_kwargs[key]!r}); use the dedicated argument")
    if algo == "ppo":
        kwargs = {**TABLE2_PPO_KWARGS, **ppo_kwargs}
        pk = dict(TABLE2_POLICY_KWARGS if policy_kwargs is None else policy_kwargs)
        return PPO("MlpPolicy", env, seed=seed, policy_kwargs=pk, verbose=verbose, device="cpu", **kwargs)
    from sb3_contrib import RecurrentPPO

    from cfb_sb3.rl2.sequence import use_sequence_lstm

    kwargs = {**TABLE3_PPO_KWARGS, **ppo_kwargs}
    pk = dict(TABLE3_POLICY_KWARGS if policy_kwargs is None else policy_kwargs)
    model = RecurrentPPO("MlpLstmPolicy", env, seed=seed, policy_kwargs=pk, verbose=verbose, device="cpu", **kwargs)
    if sequence_lstm:
        use_sequence_lstm(model.policy)
    return model


def default_method_label(init: MetaInit) -> str:
    """The ``method`` label of a curve adapted from ``init`` when none is given.

    ``"ppo"`` for a random initialisation (``None``), the file name without ``.zip`` for a zip
    (``"causal_maml.zip"`` -> ``"causal_maml"``), the algorithm for a model (``"maml"``;
    ``"pretrained_ppo"`` for an SB3 PPO), else (a policy or a ``state_dict``) ``"pretrained"``.
    """
    if init is None:
        return "ppo"
    if isinstance(init, str | os.PathLike):
        name = Path(init).name
        return name[: -len(".zip")] if name.endswith(".zip") else name
    if isinstance(init, BaseAlgorithm):
        name = type(init).__name__.lower()
        return f"pretrained_{name}" if name in ("ppo", "recurrentppo") else name
    return "pretrained"


@overload
def adapt(
    init: MetaInit,
    env_id: str,
    task: int,
    *,
    domain: str = ...,
    seed: int = ...,
    n_iterations: int = ...,
    n_steps: int = ...,
    n_envs: int = ...,
    backend: str = ...,
    method: str | None = ...,
    algo: str = ...,
    ppo_kwargs: Mapping[str, Any] | None = ...,
    policy_kwargs: Mapping[str, Any] | None = ...,
    env_kwargs: Mapping[str, Any] | None = ...,
    env: VecEnv | gym.Env | None = ...,
    env_wrapper: Callable[[VecEnv], VecEnv] | None = ...,
    callback: BaseCallback | list[BaseCallback] | None = ...,
    torch_threads: int | None = ...,
    sequence_lstm: bool = ...,
    progress_bar: bool = ...,
    verbose: int = ...,
    return_model: Literal[False] = ...,
) -> pd.DataFrame: ...


@overload
def adapt(
    init: MetaInit,
    env_id: str,
    task: int,
    *,
    domain: str = ...,
    seed: int = ...,
    n_iterations: int = ...,
    n_steps: int = ...,
    n_envs: int = ...,
    backend: str = ...,
    method: str | None = ...,
    algo: str = ...,
    ppo_kwargs: Mapping[str, Any] | None = ...,
    policy_kwargs: Mapping[str, Any] | None = ...,
    env_kwargs: Mapping[str, Any] | None = ...,
    env: VecEnv | gym.Env | None = ...,
    env_wrapper: Callable[[VecEnv], VecEnv] | None = ...,
    callback: BaseCallback | list[BaseCallback] | None = ...,
    torch_threads: int | None = ...,
    sequence_lstm: bool = ...,
    progress_bar: bool = ...,
    verbose: int = ...,
    return_model: Literal[True],
) -> tuple[pd.DataFrame, BaseAlgorithm]: ...


def adapt(
    init: MetaInit,
    env_id: str,
    task: int,
    *,
    domain: str = "target",
    seed: int = 0,
    n_iterations: int = 4000,
    n_steps: int = 512,
    n_envs: int = 1,
    backend: str = "tabular",
    method: str | None = None,
    algo: str = "ppo",
    ppo_kwargs: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    env: VecEnv | gym.Env | None = None,
    env_wrapper: Callable[[VecEnv], VecEnv] | None = None,
    callback: BaseCallback | list[BaseCallback] | None = None,
    torch_threads: int | None = 1,
    sequence_lstm: bool = False,
    progress_bar: bool = False,
    verbose: int = 0,
    return_model: bool = False,
) -> pd.DataFrame | tuple[pd.DataFrame, BaseAlgorithm]:
    """Adapt a meta-initialisation to one task with PPO and return its learning curve.

    PPO hyperparameters default to Table 2 (lr 3e-4, ``n_steps`` 512, batch 128, 10 epochs, clip 0.2,
    γ 0.99, λ 0.95, entropy 1e-4, critic 1.0; :data:`~cfb_sb3.common.policies.TABLE2_PPO_KWARGS`).  The
    meta-initialisation sets the policy's parameters (actor, critic and, for RL², the LSTMs); the Adam
    optimiser starts fresh.

    :param init: the meta-initialisation (see :func:`load_init`); ``None`` is PPO from a random
        initialisation, the reference row of the paper's figures.
    :param env_id: a registered Windy MiniGrid id.
    :param task: index into ``domain``'s task list.
    :param domain: ``"target"`` (the paper's evaluation) or ``"source"``.
    :param seed: seed of everything (SB3's ``seed=``: python, numpy, torch, env, action space).
    :param n_iterations: PPO iterations (rows of the curve); 4,000 in the paper.
    :param n_steps: frames per iteration and copy (SB3's ``n_steps``); an iteration has ``n_steps * n_envs``.
    :param n_envs: parallel env copies.
    :param backend: ``"tabular"`` (exact compiled dynamics in numpy) or ``"minigrid"``.
    :param method: label written to the ``method`` column (e.g. ``"causal_maml"``); default
        :func:`default_method_label` of ``init`` (``"ppo"`` only for a random initialisation).
    :param algo: ``"ppo"`` or ``"recurrent_ppo"`` (RL²; init may then be a RecurrentActorCriticPolicy).
    :param ppo_kwargs: overrides of the PPO hyperparameters (not ``n_steps``, ``seed``, ``policy_kwargs``).
    :param policy_kwargs: the architecture; default: the meta-initialisation's own when it records one
        (an SB3 model, policy or zip), else Table 2's (Table 3's for ``recurrent_ppo``).
    :param env_kwargs: extra env constructor arguments (``confounding``, ``max_steps``; 128 for RL²).
    :param env: a ready environment to adapt in instead of the one ``backend`` builds (e.g. RL²'s trial
        env over the target task, :func:`cfb_sb3.rl2.make_rl2_adaptation_env`); a ``gym.Env`` is wrapped
        in ``DummyVecEnv`` + ``Monitor``.  ``env_id`` and ``task`` are then only labels.
    :param env_wrapper: applied to the VecEnv before training.
    :param callback: extra SB3 callback(s); one returning False from ``_on_step`` stops training early
        (the unfinished iteration gets no row).
    :param torch_threads: torch CPU threads during training (restored afterwards); ``None`` leaves it.
    :param sequence_lstm: ``recurrent_ppo`` only: RecurrentPPO's LSTM over each minibatch sequence in one
        call (:mod:`cfb_sb3.rl2.sequence`): faster training (docs/costs.md), the same maths, gradients rounded
        differently in the last float32 bits (so not byte-identical to runs without it).
    :param progress_bar: SB3's progress bar.
    :param verbose: SB3 verbosity.
    :param return_model: also return the trained SB3 model.
    :return: the learning curve (columns :data:`CURVE_COLUMNS`), or ``(curve, model)``.
    """
    _check_choice("algo", algo, _ALGOS)
    _check_choice("backend", backend, _BACKENDS)
    _check_choice("domain", domain, ("source", "target"))
    n_iterations = _check_positive("n_iterations", n_iterations)
    n_steps = _check_positive("n_steps", n_steps)
    n_envs = _check_positive("n_envs", n_envs)
    if isinstance(task, bool) or not isinstance(task, int | np.integer):
        raise ValueError(f"task must be an int index into the {domain} task list, got {task!r}")
    if ppo_kwargs and "n_steps" in ppo_kwargs:
        raise ValueError(f"set n_steps through adapt(n_steps=...), not ppo_kwargs (got {ppo_kwargs['n_steps']!r})")
    state, init_kwargs, init_class = load_init(init)
    if init_class is not None:
        recurrent = "Recurrent" in init_class
        if recurrent != (algo == "recurrent_ppo"):
            expected = "recurrent_ppo" if recurrent else "ppo"
            raise ValueError(f"meta-initialisation is a {init_class}, which needs algo={expected!r}, got algo={algo!r}")
    if policy_kwargs is None and init_kwargs is not None:
        policy_kwargs = {k: v for k, v in init_kwargs.items() if k not in ("observation_space", "action_space")}

    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(_check_positive("torch_threads", torch_threads))
    try:
        if env is None:
            venv = make_adaptation_env(
                env_id, int(task), domain=domain, n_envs=n_envs, backend=backend, seed=seed, env_kwargs=env_kwargs
            )
        elif isinstance(env, VecEnv):
            venv = env
        elif isinstance(env, gym.Env):
            single = env
            venv = DummyVecEnv([lambda: Monitor(single)])
        else:
            raise ValueError(f"env must be a VecEnv or a gym.Env, got {type(env).__name__}")
        if env_wrapper is not None:
            venv = env_wrapper(venv)
        model = build_model(
            venv,
            algo=algo,
            seed=seed,
            ppo_kwargs={**(ppo_kwargs or {}), "n_steps": n_steps},
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            sequence_lstm=sequence_lstm,
        )
        if state is not None:
            _check_compatible(state, model.policy, init_kwargs)
            model.policy.load_state_dict(state)
        label = default_method_label(init) if method is None else str(method)
        recorder = LearningCurveCallback(dict(method=label, env_id=str(env_id), task=int(task), seed=int(seed)))
        extra = [] if callback is None else (list(callback) if isinstance(callback, list | tuple) else [callback])
        model.learn(
            total_timesteps=n_iterations * n_steps * venv.num_envs,
            callback=CallbackList([recorder, *extra]),
            progress_bar=progress_bar,
        )
    finally:
        th.set_num_threads(old_threads)
    curve = recorder.to_dataframe()
    return (curve, model) if return_model else curve


def adapt_many(
    init: MetaInit,
    env_id: str,
    tasks: Iterable[int],
    seeds: Iterable[int] = (0,),
    **kwargs: Any,
) -> pd.DataFrame:
    """:func:`adapt` over every ``(task, seed)`` pair, sequentially; the curves concatenated.

    :param init: the meta-initialisation, shared by all runs.
    :param env_id: a registered Windy MiniGrid id.
    :param tasks: task indices.
    :param seeds: seeds.
    :param kwargs: further :func:`adapt` arguments (not ``return_model``).
    """
    if kwargs.get("return_model"):
        raise ValueError("adapt_many does not return models; got return_model=True")
    curves = [adapt(init, env_id, int(t), seed=int(s), **kwargs) for t in tasks for s in seeds]
    if not curves:
        raise ValueError("adapt_many needs at least one task and one seed, got none")
    return pd.concat(curves, ignore_index=True)

"""DPT pretraining as an SB3-style learner: :class:`DPTLearner`.

The learner has the shape of :class:`~cfb_sb3.pretrained_ppo.PretrainedPPO`, :class:`~cfb_sb3.rl2.RL2` and
:class:`~cfb_sb3.maml.MAML`.  The constructor takes the model sources and the pretraining defaults.
:meth:`~DPTLearner.learn` runs iterations and returns the learner.  :meth:`~DPTLearner.predict` answers in SB3's
``(actions, state)`` shape, :meth:`~DPTLearner.adapt` deploys in a target task, and :meth:`~DPTLearner.save` /
:meth:`~DPTLearner.load` round-trip the network and the pretraining configuration.  The network is
:class:`~cfb_sb3.dpt.network.DPT`, held as ``learner.policy``: SB3 keeps the policy (``ActorCriticPolicy``) apart
from the algorithm (``PPO``) in the same way.

One iteration is one AdamW step on one :meth:`~cfb_sb3.dpt.context.ContextSampler.sample` batch.  The batch draws
``models_per_batch`` worlds from the sources (posterior draws for Causal-DPT, the plug-in model for DPT), rolls out
``batch_size`` in-context datasets in them and labels each query by exact planning in its world.
:func:`~cfb_sb3.dpt.training.pretrain_dpt` is this learner in one call: for the same arguments and seed both give
the same weights, tensor for tensor.  The paper gives no hyperparameter table for DPT (Tables 1–3 cover MAML,
pretrained PPO and RL²), so the defaults are :func:`~cfb_sb3.dpt.training.pretrain_dpt`'s.

The data stream
---------------
All randomness of the contexts comes from one numpy generator seeded by ``seed``.  Successive :meth:`~DPTLearner.learn`
calls continue it, so ``learn(3)`` followed by ``learn(2)`` trains exactly as ``learn(5)``.  :meth:`~DPTLearner.save`
stores the generator's position, so ``load`` followed by ``learn`` continues the run exactly as well, as long as the
sources draw only from the generator they are given.  The network needs the sources' action count, which the first
drawn world tells: the constructor draws the first batch, builds the network and keeps the batch for the first
iteration (the order :func:`~cfb_sb3.dpt.training.pretrain_dpt` has always had).

Files
-----
:meth:`DPTLearner.save` writes the zip that :meth:`DPT.save <cfb_sb3.dpt.network.DPT.save>` writes.  ``data`` holds the
network's constructor arguments and ``params`` the weights and the optimiser state.  The learner adds its own part
to SB3's ``pytorch_variables``: the pretraining arguments, the history (one row per iteration) and the position of
the data stream.  A learner's file therefore loads with :meth:`DPT.load <cfb_sb3.dpt.network.DPT.load>` and
:func:`~cfb_sb3.dpt.deployment.dpt_adapt`, which ignore that part.  A file written by ``DPT.save``, for instance of
a :func:`~cfb_sb3.dpt.training.pretrain_dpt` result, loads with :meth:`DPTLearner.load`.  The pretraining arguments
then take their defaults, except the context length and the seed, which come from the network.
"""

from __future__ import annotations

import contextlib
import pathlib
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, ClassVar, cast

import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

from cfb_sb3.core.sources import SourcesLike
from cfb_sb3.dpt.context import ContextSampler
from cfb_sb3.dpt.deployment import dpt_adapt
from cfb_sb3.dpt.network import DPT, positive_int

__all__ = ["DPTLearner"]

#: the tag that :meth:`DPT.save` writes into ``data`` and :meth:`DPT.load` checks
_DPT_CLASS = "cfb_sb3.dpt.DPT"
#: the learner's entry in the zip's ``pytorch_variables``
_LEARNER_ENTRY = "dpt_learner"
#: the keys of a context passed to :meth:`DPTLearner.predict` (``mask`` is optional)
_CONTEXT_KEYS = ("obs", "actions", "rewards", "next_obs")


class DPTLearner:
    """Causal-DPT / DPT: pretrain a :class:`~cfb_sb3.dpt.network.DPT` on in-context datasets from model sources.

    The name: ``DPT`` already names the network (the ``nn.Module``), as ``ActorCriticPolicy`` names PPO's.  A class
    called ``DecisionPretrainedTransformer`` would spell out the same acronym and read as the network itself.
    ``DPTLearner`` is the object that trains a DPT and holds it as :attr:`policy`.

    Causal-DPT passes the posterior samplers of :func:`cfb_sb3.posterior.sources.build_sources`
    (``variant="causal"``), DPT the naive models (``variant="naive"``)::

        sources, obs_tables = build_sources("WindyPickUpKey-v0", variant="causal")
        learner = DPTLearner(sources, obs_tables, seed=0).learn(2000)
        curve = learner.adapt("WindyPickUpKey-v0", task=0, n_iterations=4000)

    :param sources: one source per task (``sample(rng) -> TabularModel``: a posterior sampler, a naive model) or a
        plain :class:`~cfb_sb3.core.cmdp.TabularModel` per task.  ``None`` only with ``_init_setup_model=False``
        (loading); call :meth:`set_sources` before learning.
    :param obs_tables: one (S_task, obs_dim) observation table per source (``None`` with ``sources=None``).
    :param batch_size: contexts per iteration.
    :param context_len: transitions per context, also the network's context length (the deployment context).
    :param max_steps: episode limit of the context rollouts (Table 2: 512) and default planning horizon.
    :param gamma: discount of the optimal-action labels.
    :param seed: seed of the data stream and of the weight initialisation.
    :param behaviour: ``"random"`` or ``"mixed"`` context behaviour (see :mod:`cfb_sb3.dpt.context`).
    :param models_per_batch: (task, world) draws per iteration, each planned once.
    :param planning_horizon: backward-induction horizon of the labels (default ``max_steps``).
    :param task_weights: task probabilities (default uniform).
    :param d_model: embedding width.
    :param n_layers: encoder layers.
    :param n_heads: attention heads (must divide ``d_model``).
    :param learning_rate: AdamW step size.
    :param weight_decay: AdamW weight decay.
    :param torch_threads: torch CPU threads while drawing and training (restored afterwards); ``None`` leaves it.
    :param device: torch device of the network.
    :param verbose: 0 silent; 1 prints a progress line (loss, accuracy, ETA) after the first iteration of
        :meth:`learn` and about every 10% (``learn(progress_bar=True)`` shows a tqdm bar instead or as well).
    :param _init_setup_model: build the network at construction (False when loading).
    """

    #: the pretraining arguments saved with the learner (named as the constructor's)
    PRETRAINING_KEYS: ClassVar[tuple[str, ...]] = (
        "batch_size",
        "context_len",
        "max_steps",
        "gamma",
        "seed",
        "behaviour",
        "models_per_batch",
        "planning_horizon",
        "task_weights",
        "torch_threads",
        "verbose",
    )
    #: the network's arguments (saved in its own config)
    NETWORK_KEYS: ClassVar[tuple[str, ...]] = ("d_model", "n_layers", "n_heads", "learning_rate", "weight_decay")

    policy: DPT
    sampler: ContextSampler | None

    def __init__(
        self,
        sources: SourcesLike | None,
        obs_tables: Sequence[np.ndarray] | None,
        *,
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
        torch_threads: int | None = 1,
        device: str | th.device = "cpu",
        verbose: int = 0,
        _init_setup_model: bool = True,
    ) -> None:
        self.batch_size = positive_int("batch_size", batch_size)
        self.context_len = positive_int("context_len", context_len)
        self.max_steps = positive_int("max_steps", max_steps)
        if (
            isinstance(gamma, bool)
            or not isinstance(gamma, int | float | np.integer | np.floating)
            or not 0.0 <= float(gamma) <= 1.0
        ):
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        self.seed = int(seed)
        self.behaviour = behaviour
        self.models_per_batch = positive_int("models_per_batch", models_per_batch)
        self.planning_horizon = None if planning_horizon is None else positive_int("planning_horizon", planning_horizon)
        self.task_weights = None if task_weights is None else [float(w) for w in task_weights]
        self.torch_threads = None if torch_threads is None else positive_int("torch_threads", torch_threads)
        if isinstance(verbose, bool) or not isinstance(verbose, int | np.integer):
            raise ValueError(f"verbose must be an integer (0 silent, 1 progress lines), got {verbose!r}")
        self.verbose = int(verbose)
        self.device = th.device(device)
        self.policy_kwargs: dict[str, Any] = dict(
            d_model=d_model, n_layers=n_layers, n_heads=n_heads, learning_rate=learning_rate, weight_decay=weight_decay
        )
        #: the data stream: every context's randomness (see the module docstring)
        self._rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7]))
        #: a batch drawn before the network existed, with the stream's state before it: the next iteration's data
        self._pending: tuple[Mapping[str, Any], dict[str, th.Tensor]] | None = None
        self.sampler = None
        if sources is not None or obs_tables is not None:
            if sources is None or obs_tables is None:
                raise ValueError("give both sources and obs_tables (one (S_task, obs_dim) table per source), or neither")
            self.set_sources(sources, obs_tables)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        """Build the network; its action count comes from the first batch, which the first iteration then uses."""
        if self.sampler is None:
            raise ValueError("sources and obs_tables are needed to build the network (None only when loading), got None")
        with self._torch_threads():
            state = self._rng.bit_generator.state
            batch = self._sample()
            self._pending = (state, batch)
            self.policy = DPT(
                self.sampler.obs_dim,
                int(cast(int, self.sampler.n_actions)),  # set by the first batch's draws just above
                context_len=self.context_len,
                seed=self.seed,
                device=self.device,
                **self.policy_kwargs,
            )

    def set_sources(self, sources: SourcesLike, obs_tables: Sequence[np.ndarray]) -> None:
        """Set (or replace, e.g. after :meth:`load`) the sources; the data stream continues where it was.

        :param sources: one source per task, as for the constructor.
        :param obs_tables: one (S_task, obs_dim) observation table per source.
        """
        sampler = ContextSampler(
            sources,
            obs_tables,
            context_len=self.context_len,
            max_steps=self.max_steps,
            gamma=self.gamma,
            behaviour=self.behaviour,
            task_weights=self.task_weights,
            planning_horizon=self.planning_horizon,
        )
        policy = getattr(self, "policy", None)
        if policy is not None and sampler.obs_dim != policy.obs_dim:
            raise ValueError(
                f"the sources' observation tables have obs_dim={sampler.obs_dim}; the DPT expects {policy.obs_dim}"
            )
        if self._pending is not None:  # drawn from the old sources: draw it again from the new ones
            self._rng.bit_generator.state = self._pending[0]
            self._pending = None
        self.sampler = sampler

    @contextlib.contextmanager
    def _torch_threads(self) -> Iterator[None]:
        old = th.get_num_threads()
        if self.torch_threads is not None:
            th.set_num_threads(self.torch_threads)
        try:
            yield
        finally:
            th.set_num_threads(old)

    def _sample(self) -> dict[str, th.Tensor]:
        assert self.sampler is not None  # checked by the callers
        policy = getattr(self, "policy", None)
        device = self.device if policy is None else policy.device
        return self.sampler.sample(self.batch_size, self._rng, models_per_batch=self.models_per_batch, device=device)

    def _next_batch(self) -> dict[str, th.Tensor]:
        if self._pending is not None:
            batch, self._pending = self._pending[1], None
            return batch
        return self._sample()

    def _check_policy(self) -> None:
        """The network fits the sources (known once a batch has been drawn: the action count comes from a world)."""
        assert self.sampler is not None
        p, s = self.policy, self.sampler
        if (p.obs_dim, p.n_actions) != (s.obs_dim, s.n_actions) or p.context_len < self.context_len:
            raise ValueError(
                f"the DPT has obs_dim={p.obs_dim}, n_actions={p.n_actions}, context_len={p.context_len}; "
                f"the sources need obs_dim={s.obs_dim}, n_actions={s.n_actions}, context_len>={self.context_len}"
            )

    # ------------------------------------------------------------------ learning
    @property
    def history(self) -> list[dict[str, float]]:
        """One dict per iteration so far (``iteration``, ``loss``, ``accuracy``, ``wall_time``): the network's."""
        return self.policy.history

    def learn(self, n_iterations: int = 2000, *, progress_bar: bool = False) -> DPTLearner:
        """Run ``n_iterations`` pretraining iterations, one AdamW step on one fresh batch each.

        :param n_iterations: iterations (gradient steps); successive calls continue the data stream.
        :param progress_bar: show a tqdm bar over iterations.
        :return: self
        """
        n_iterations = positive_int("n_iterations", n_iterations)
        if self.sampler is None:
            raise ValueError("no sources: pass sources and obs_tables to DPTLearner(...) or load(), or call set_sources()")
        if getattr(self, "policy", None) is None:
            raise ValueError("no network: build the learner with _init_setup_model=True or load() one")
        policy = self.policy
        pbar = None
        if progress_bar:
            from tqdm.auto import tqdm

            pbar = tqdm(total=n_iterations, desc="iterations")
        every = max(1, n_iterations // 10)  # the first iteration gives the first ETA, then about every 10%
        start = len(policy.history)
        try:
            with self._torch_threads():
                t0 = time.perf_counter()
                for it in range(1, n_iterations + 1):
                    batch = self._next_batch()
                    if it == 1:
                        self._check_policy()
                    loss, acc = policy.train_step(batch)
                    elapsed = time.perf_counter() - t0
                    policy.history.append(dict(iteration=start + it, loss=loss, accuracy=acc, wall_time=elapsed))
                    if pbar is not None:
                        pbar.update(1)
                    if self.verbose >= 1 and (it == 1 or it % every == 0 or it == n_iterations):
                        eta = elapsed / it * (n_iterations - it)
                        print(
                            f"DPT iteration {it}/{n_iterations}  loss {loss:.4f}  accuracy {acc:.3f}  "
                            f"{elapsed:.1f} s elapsed  ETA {eta:.1f} s",
                            flush=True,
                        )
        finally:
            if pbar is not None:
                pbar.close()
        return self

    # ------------------------------------------------------------------ acting
    def predict(
        self,
        observation: np.ndarray,
        context: Mapping[str, Any] | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, None]:
        """The action DPT takes at ``observation`` given an in-context dataset (SB3's ``predict`` shape).

        DPT's "state" is its context, which the caller keeps (:func:`~cfb_sb3.dpt.deployment.dpt_adapt` keeps the
        most recent ``context_len`` transitions of a task); the second return value is therefore always ``None``.

        :param observation: (obs_dim,) or (n, obs_dim) observations.
        :param context: the in-context dataset, as for :meth:`action_probabilities`.
        :param deterministic: the most probable action instead of a sample (sampling uses torch's global generator,
            as SB3's policies do).
        :return: ``(actions, None)``; ``actions`` has shape () for one observation, (n,) for n.
        """
        single = np.ndim(observation) == 1
        probs = self._probabilities(observation, context)
        actions = probs.argmax(1) if deterministic else th.multinomial(probs, 1)[:, 0]
        out = actions.cpu().numpy()
        return (out.squeeze(0) if single else out), None

    def action_probabilities(self, observation: np.ndarray, context: Mapping[str, Any] | None = None) -> np.ndarray:
        """DPT's action distribution at each observation given an in-context dataset, shape (n, n_actions).

        :param observation: (obs_dim,) or (n, obs_dim) observations (one observation counts as n = 1).
        :param context: ``None`` (the empty context) or arrays ``obs`` (L, obs_dim), ``actions`` (L,), ``rewards``
            (L,), ``next_obs`` (L, obs_dim) and optionally ``mask`` (L,) bool (True where a slot holds a
            transition), shared by every observation; or the same with a leading axis n, one context per
            observation.  ``L <= context_len``.
        """
        return self._probabilities(observation, context).double().cpu().numpy()

    def _probabilities(self, observation: np.ndarray, context: Mapping[str, Any] | None) -> th.Tensor:
        policy = self.policy
        obs = np.asarray(observation, dtype=np.float32)
        obs = obs[None] if obs.ndim == 1 else obs
        if obs.ndim != 2 or obs.shape[1] != policy.obs_dim:
            raise ValueError(
                f"observation must have shape ({policy.obs_dim},) or (n, {policy.obs_dim}), got {np.shape(observation)}"
            )
        return policy.action_probs(self._context_batch(th.as_tensor(obs, device=policy.device), context))

    def _context_batch(self, query: th.Tensor, context: Mapping[str, Any] | None) -> dict[str, th.Tensor]:
        """:meth:`DPT.forward`'s batch dict for ``query`` (n, obs_dim) and a shared or per-query ``context``."""
        policy, n, dev = self.policy, query.shape[0], query.device
        if context is None:
            empty = np.zeros((0, policy.obs_dim))
            context = dict(obs=empty, actions=np.zeros(0, dtype=np.int64), rewards=np.zeros(0), next_obs=empty)
        missing = [k for k in _CONTEXT_KEYS if k not in context]
        if missing:
            raise ValueError(f"context misses {missing}; expected arrays {list(_CONTEXT_KEYS)} (and optionally 'mask')")
        actions = np.asarray(context["actions"])
        if actions.ndim not in (1, 2):
            raise ValueError(f"context['actions'] must have shape (L,) or (n, L), got {actions.shape}")
        shared = actions.ndim == 1
        length = actions.shape[-1]
        lead = (length,) if shared else (n, length)
        mask_value = context.get("mask")
        fields: dict[str, tuple[Any, tuple[int, ...], th.dtype]] = {
            "obs": (context["obs"], (*lead, policy.obs_dim), th.float32),
            "actions": (actions, lead, th.long),
            "rewards": (context["rewards"], lead, th.float32),
            "next_obs": (context["next_obs"], (*lead, policy.obs_dim), th.float32),
            "mask": (np.ones(lead, dtype=bool) if mask_value is None else mask_value, lead, th.bool),
        }
        batch = dict(query_obs=query)
        for key, (value, shape, dtype) in fields.items():
            array = np.asarray(value)
            if array.shape != shape:
                raise ValueError(f"context[{key!r}] must have shape {shape}, got {array.shape}")
            tensor = th.as_tensor(array, dtype=dtype, device=dev)
            batch[key] = tensor.expand(n, *shape) if shared else tensor
        real = batch["actions"][batch["mask"]]
        if real.numel() and (int(real.min()) < 0 or int(real.max()) >= policy.n_actions):
            raise ValueError(f"context actions must lie in [0, {policy.n_actions}), got {int(real.min())}..{int(real.max())}")
        return batch

    def adapt(self, env_id: str, task: int, **kwargs: Any) -> pd.DataFrame:
        """Deploy the DPT online in one task's true dynamics: :func:`~cfb_sb3.dpt.deployment.dpt_adapt` on :attr:`policy`.

        :param env_id: a registered Windy MiniGrid id.
        :param task: index into the domain's task list (``domain="target"`` by default).
        :param kwargs: further :func:`~cfb_sb3.dpt.deployment.dpt_adapt` arguments (``n_iterations``, ``n_steps``,
            ``seed``, ``domain``, ``method``, ...); ``torch_threads`` defaults to the learner's.
        :return: the learning curve (:data:`cfb_sb3.common.adaptation.CURVE_COLUMNS`).
        """
        kwargs.setdefault("torch_threads", self.torch_threads)
        return dpt_adapt(self.policy, env_id, task, **kwargs)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | pathlib.Path) -> None:
        """Save to :meth:`DPT.save`'s zip plus the learner's part (see the module docstring).

        :param path: file path (``.zip`` is appended by SB3 if missing).
        """
        policy = self.policy
        stream = self._pending[0] if self._pending is not None else self._rng.bit_generator.state
        learner = dict(
            config={key: getattr(self, key) for key in self.PRETRAINING_KEYS},
            history=[dict(row) for row in policy.history],
            data_stream=stream,
        )
        save_to_zip_file(
            path,
            data={**policy.config, "class": _DPT_CLASS},
            params={"policy": policy.state_dict(), "optimizer": policy.optimizer.state_dict()},
            pytorch_variables={_LEARNER_ENTRY: learner},
        )

    @classmethod
    def load(
        cls,
        path: str | pathlib.Path,
        sources: SourcesLike | None = None,
        obs_tables: Sequence[np.ndarray] | None = None,
        *,
        device: str | th.device = "cpu",
        **kwargs: Any,
    ) -> DPTLearner:
        """Load a learner saved with :meth:`save`, or a network saved with :meth:`DPT.save` (e.g. by ``pretrain_dpt``).

        A file of :meth:`DPT.save` holds the network, its seed and ``context_len`` but not the learner's state: its
        pretraining arguments are this class's defaults (or ``kwargs``) and its data stream starts afresh from the
        seed, so a further :meth:`learn` draws the contexts a learner made with that seed draws first, not those that
        would have followed the saved run (a learner's :meth:`save` file keeps both and continues where it stopped).

        :param path: the zip file.
        :param sources: the sources to continue learning with (also later with :meth:`set_sources`); not needed to
            :meth:`predict`, :meth:`adapt` or :meth:`save`.
        :param obs_tables: their observation tables.
        :param device: torch device of the network.
        :param kwargs: pretraining arguments to change (any of :attr:`PRETRAINING_KEYS` but ``seed``: the data
            stream continues from the file).
        :return: the learner
        """
        allowed = [key for key in cls.PRETRAINING_KEYS if key != "seed"]
        unknown = sorted(set(kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"load() cannot set {unknown}; expected some of {allowed}")
        policy = DPT.load(path, device=device)  # checks that the file holds a DPT
        _, _, variables = load_from_zip_file(path, device=device)
        saved = cast(dict[str, Any], (variables or {}).get(_LEARNER_ENTRY, {}))
        config = {"context_len": policy.context_len, "seed": int(policy.config["seed"]), **saved.get("config", {}), **kwargs}
        network = {key: policy.config[key] for key in cls.NETWORK_KEYS}
        self = cls(None, None, **config, **network, device=device, _init_setup_model=False)
        self.policy = policy
        policy.history = [dict(row) for row in saved.get("history", [])]
        if "data_stream" in saved:
            self._rng.bit_generator.state = saved["data_stream"]
        if sources is not None or obs_tables is not None:
            if sources is None or obs_tables is None:
                raise ValueError("give both sources and obs_tables (one (S_task, obs_dim) table per source), or neither")
            self.set_sources(sources, obs_tables)
        return self

"""Initialisation diagnostics: the exact starting point of every meta-policy on every target task.

For each method with a feed-forward meta-policy (pretrained PPO and MAML variants, and PPO's own random
initialisation), seed and target task, ``init_diagnostics.csv`` holds

* ``init_value``: the exact discounted return of the policy before adaptation in the target task's true
  interventional model (the tabular core; no rollouts);
* ``passage_prob``: the exact probability that its episodes enter a windy passage (the confounded risk);
* ``lava_prob``: the exact probability that they end in lava;
* ``init_entropy``: its mean action entropy over the states its own episodes visit (how deterministic
  the starting point is; ``log 5 = 1.61`` is uniform);
* ``optimum``: the wind-blind optimum of that task, for scale.

DPT's rows (``dpt``, ``causal_dpt``, ``oracle_dpt``) measure its *empty-context* policy: what it plays in
the task before it has seen any transition of it (:meth:`cfb_sb3.dpt.DPT.empty_context_policy`), i.e. its
first action of deployment; later actions depend on the context it gathers. RL² policies depend on an LSTM
state from their first step and have no single table; their rows are left out.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pandas as pd

from cfb_sb3.common.evaluation import hitting_probability, policy_entropy, policy_table, policy_value

from cfb_sb3.experiments.spec import ExperimentSpec

if TYPE_CHECKING:  # for the annotations only: SB3 and the envs load when a diagnostic runs
    from stable_baselines3.common.policies import ActorCriticPolicy
    from windy_minigrid import WindyMiniGridEnv

    from cfb_sb3.common.policies import PolicyLike

__all__ = [
    "DIAGNOSTIC_COLUMNS",
    "TargetTask",
    "diagnostics_summary",
    "init_diagnostics",
    "layout_states",
    "merge_diagnostics",
    "passage_states",
    "policy_from_zip",
    "write_init_diagnostics",
]

#: the columns that name one row: one meta-policy on one target task
DIAGNOSTIC_KEYS = ["method", "seed", "task"]
DIAGNOSTIC_COLUMNS = [*DIAGNOSTIC_KEYS, "init_value", "passage_prob", "lava_prob", "init_entropy", "optimum"]
#: methods whose meta-policy is a feed-forward ActorCriticPolicy (a table over states)
TABLE_METHODS = (
    "ppo",
    "pretrained_ppo",
    "causal_pretrained_ppo",
    "oracle_pretrained_ppo",
    "causal_mean_pretrained_ppo",
    "maml",
    "causal_maml",
    "oracle_maml",
)
#: methods whose meta-policy is a DPT (measured through its empty-context policy table)
DPT_METHODS = ("dpt", "causal_dpt", "oracle_dpt")


def layout_states(env_id: str, task: int, kind: str, domain: str = "target", **env_kwargs: Any) -> np.ndarray:
    """(S,) bool: the states of a Windy task whose cell lies in the layout's ``kind`` (``"passages"``, ``"lava"``)."""
    import gymnasium as gym

    from cfb_sb3.windy.tasks import compile_task

    cmdp = compile_task(env_id, task, domain=domain, **env_kwargs)
    env = gym.make(env_id, task=task, domain=domain, **env_kwargs)
    try:
        cells = getattr(cast("WindyMiniGridEnv", env.unwrapped).layout, kind)
    finally:
        env.close()
    labels = cmdp.state_labels or []
    return np.array([(x, y) in cells for x, y, *_ in labels], dtype=bool)


def passage_states(env_id: str, task: int, domain: str = "target", **env_kwargs: Any) -> np.ndarray:
    """(S,) bool: the states of a Windy task whose cell lies in a windy passage."""
    return layout_states(env_id, task, "passages", domain=domain, **env_kwargs)


def policy_from_zip(path: str | Path, obs_dim: int, n_actions: int) -> ActorCriticPolicy:
    """The ``ActorCriticPolicy`` stored in an SB3 / MAML zip, on the CPU."""
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    from cfb_sb3.common.adaptation import load_init

    state, kwargs, _ = load_init(str(path))
    kwargs = {k: v for k, v in (kwargs or {}).items() if k not in ("observation_space", "action_space")}
    obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    policy = ActorCriticPolicy(obs_space, spaces.Discrete(n_actions), lambda _: 0.0, **kwargs)
    assert state is not None
    policy.load_state_dict(state)
    return policy


def _scratch_policy(spec: ExperimentSpec, task: int, seed: int) -> ActorCriticPolicy:
    """PPO's random initialisation exactly as :func:`cfb_sb3.common.adaptation.adapt` builds it."""
    from cfb_sb3.common.adaptation import build_model, make_adaptation_env

    venv = make_adaptation_env(spec.env_id, task, domain="target", seed=seed, env_kwargs=spec.env_kwargs())
    try:
        return cast("ActorCriticPolicy", build_model(venv, algo="ppo", seed=seed, ppo_kwargs={"n_steps": spec.n_steps}).policy)
    finally:
        venv.close()


class TargetTask:
    """One target task's exact twin and the masks the diagnostics need, built once for many policies.

    :param env_id: a registered Windy MiniGrid id.
    :param task: target-domain task index.
    :param env_kwargs: env constructor arguments (``confounding``, ...).
    """

    def __init__(self, env_id: str, task: int, **env_kwargs: Any) -> None:
        from cfb_sb3.windy.tasks import compile_task

        self.cmdp = compile_task(env_id, task, domain="target", **env_kwargs)
        self.obs = np.asarray(self.cmdp.obs_table, dtype=np.float32)
        self.passages = passage_states(env_id, task, **env_kwargs)
        self.lava = layout_states(env_id, task, "lava", **env_kwargs)
        self.optimum = self.cmdp.evaluate(self.cmdp.optimal_policy())

    def measure(self, policy: PolicyLike | np.ndarray) -> dict[str, float]:
        """``init_value``, ``passage_prob``, ``lava_prob``, ``init_entropy`` and ``optimum`` of a policy.

        :param policy: an SB3 policy (or algorithm), or an (S, X) table of action probabilities.
        """
        cmdp, horizon = self.cmdp, self.cmdp.horizon
        pi = np.asarray(policy, dtype=np.float64) if isinstance(policy, np.ndarray) else policy_table(policy, self.obs)
        return {
            "init_value": policy_value(pi, cmdp, horizon, cmdp.gamma),
            "passage_prob": hitting_probability(pi, cmdp, self.passages, horizon),
            "lava_prob": hitting_probability(pi, cmdp, self.lava, horizon),
            "init_entropy": policy_entropy(pi, cmdp, horizon),
            "optimum": self.optimum,
        }


def init_diagnostics(spec: ExperimentSpec, out_dir: str | Path) -> pd.DataFrame:
    """Rows of ``init_diagnostics.csv`` for the meta-initialisations in ``out_dir/models`` (see module doc)."""
    root = Path(out_dir)
    rows = []
    for task in spec.target_tasks:
        target = TargetTask(spec.env_id, task, **spec.env_kwargs())
        for method in spec.methods:
            if method not in TABLE_METHODS + DPT_METHODS:
                continue
            for seed in spec.seeds:
                policy: PolicyLike | np.ndarray
                if method == "ppo":
                    policy = _scratch_policy(spec, task, seed)
                elif method in DPT_METHODS:
                    path = root / "models" / f"{method}__seed{seed}.zip"
                    if not path.is_file():
                        continue
                    from cfb_sb3.dpt import DPT

                    policy = DPT.load(path).empty_context_policy(target.obs)
                else:
                    path = root / "models" / f"{method}__seed{seed}.zip"
                    if not path.is_file():
                        continue
                    policy = policy_from_zip(path, target.obs.shape[1], target.cmdp.n_actions)
                rows.append({"method": method, "seed": int(seed), "task": int(task), **target.measure(policy)})
    frame = pd.DataFrame(rows, columns=DIAGNOSTIC_COLUMNS)
    return frame.sort_values(DIAGNOSTIC_KEYS, kind="stable").reset_index(drop=True)


def merge_diagnostics(old: pd.DataFrame, new: pd.DataFrame) -> pd.DataFrame:
    """``new``'s rows plus those of ``old`` whose (method, seed, task) ``new`` does not measure.

    A run restricted with ``--methods`` (or ``--seeds``, ``--tasks``) measures only its own meta-policies;
    the rows other invocations wrote into the same folder are kept, not dropped.
    """
    missing = [c for c in DIAGNOSTIC_KEYS if c not in old]
    if missing:
        raise ValueError(f"init_diagnostics.csv lacks the key column(s) {missing}; its columns: {list(old.columns)}")

    def index(frame: pd.DataFrame) -> pd.MultiIndex:
        return pd.MultiIndex.from_frame(frame[DIAGNOSTIC_KEYS].astype({"seed": int, "task": int}))

    kept = old[~index(old).isin(index(new))].reindex(columns=new.columns)
    parts = [f for f in (kept, new) if not f.empty]  # pandas warns on concatenating empty frames
    merged = pd.concat(parts, ignore_index=True) if parts else new
    return merged.sort_values(DIAGNOSTIC_KEYS, kind="stable").reset_index(drop=True)


def write_init_diagnostics(spec: ExperimentSpec, out_dir: str | Path) -> None:
    """Write ``out_dir/init_diagnostics.csv`` (atomically): the runner's step after meta-training.

    Rows already in the file for meta-policies this spec does not measure are kept (:func:`merge_diagnostics`).
    """
    from cfb_sb3.experiments.io import atomic_write_csv

    path = Path(out_dir) / "init_diagnostics.csv"
    new = init_diagnostics(spec, out_dir)
    old = pd.read_csv(path) if path.is_file() and path.stat().st_size > 0 else pd.DataFrame(columns=DIAGNOSTIC_COLUMNS)
    atomic_write_csv(path, merge_diagnostics(old, new))


def diagnostics_summary(out_dir: str | Path) -> pd.DataFrame:
    """Per method, the means over seeds and tasks of ``init_diagnostics.csv`` (empty if there is none)."""
    path = Path(out_dir) / "init_diagnostics.csv"
    if not path.is_file():
        return pd.DataFrame()
    frame = pd.read_csv(path)
    if frame.empty:
        return pd.DataFrame()
    cols = ["init_value", "passage_prob", "lava_prob", "init_entropy"]
    return frame.groupby("method", sort=False)[[c for c in cols if c in frame]].mean().reset_index()

"""DPT deployed in a target task: in-context adaptation, no weight update.

Online deployment (:func:`dpt_adapt`)
--------------------------------------
In the true target task, DPT samples every action from its prediction given the agent's own most
recent ``context_len`` transitions in that task (accumulated across episodes).  There are no gradient
updates: all adaptation is in context.  The learning curve has the columns of
:func:`cfb_sb3.common.adaptation.adapt` (:data:`~cfb_sb3.common.adaptation.CURVE_COLUMNS`), one row per ``n_steps``
frames.  Deployment runs the encoder through :meth:`DPT.query_logits`, which caches what does not depend
on the query (each context token's embedding and first-layer projections, every state's query token)
and computes the last layer at the query only: the same logits up to float rounding, about 1.3x less
CPU per frame than :meth:`DPT.logits_from_embeddings`.
"""

from __future__ import annotations

import pathlib
import time
from typing import Any

import numpy as np
import pandas as pd
import torch as th


from cfb_sb3.dpt.network import DPT, positive_int

__all__ = ["dpt_adapt"]


# ---------------------------------------------------------------------- online deployment
def dpt_adapt(
    model: DPT | str | pathlib.Path,
    env_id: str,
    task: int,
    *,
    domain: str = "target",
    n_iterations: int = 4000,
    n_steps: int = 512,
    seed: int = 0,
    method: str = "dpt",
    confounding: str = "strong",
    n_envs: int = 1,
    greedy: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    torch_threads: int | None = 1,
) -> pd.DataFrame:
    """Deploy a pretrained DPT online in one task's true dynamics and return its learning curve.

    The task is compiled as ``gym.make(env_id, task=task, domain=domain, confounding=...).unwrapped
    .to_cmdp(with_demonstrator=False)`` (cached by :func:`cfb_sb3.windy.tasks.compile_task`) and stepped in
    :class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` (the structural model, wind hidden).  Every action is sampled
    from DPT's prediction at the current observation given the agent's own most recent ``context_len``
    transitions in this task (kept across episodes); DPT's weights never change.

    :param model: a :class:`DPT` or the path of one saved with :meth:`DPT.save`.
    :param env_id: a registered Windy MiniGrid id.
    :param task: index into ``domain``'s task list.
    :param domain: ``"target"`` (the paper's evaluation) or ``"source"``.
    :param n_iterations: rows of the curve.
    :param n_steps: frames per row and copy (512 in the paper).
    :param seed: seed of the env and of the action sampling (bit-reproducible except ``wall_time``).
    :param method: label of the ``method`` column (``"dpt"``, ``"causal-dpt"``).
    :param confounding: the env's wind level, ``"strong"`` or ``"weak"``.
    :param n_envs: independent deployments stepped (and run through DPT) together, each with its own
        context; a row then covers ``n_steps * n_envs`` frames and the episodes of all of them.
    :param greedy: take the argmax action instead of sampling.
    :param env_kwargs: further env constructor arguments (e.g. ``max_steps``).
    :param torch_threads: torch CPU threads (restored afterwards); ``None`` leaves it.
    :return: DataFrame with :data:`cfb_sb3.common.adaptation.CURVE_COLUMNS` and their dtypes.
    """
    from cfb_sb3.common.adaptation import CURVE_COLUMNS
    from cfb_sb3.windy.tasks import compile_task
    from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv

    if domain not in ("source", "target"):
        raise ValueError(f"unknown domain {domain!r}; expected one of ['source', 'target']")
    if isinstance(task, bool) or not isinstance(task, int | np.integer):
        raise ValueError(f"task must be an int index into the {domain} task list, got {task!r}")
    n_iterations, n_steps = positive_int("n_iterations", n_iterations), positive_int("n_steps", n_steps)
    n_envs = positive_int("n_envs", n_envs)
    if not isinstance(model, DPT):
        model = DPT.load(model)
    kwargs = {"confounding": confounding, **(env_kwargs or {})}
    cmdp = compile_task(env_id, int(task), domain=domain, **kwargs)
    obs_table = np.asarray(cmdp.obs_table, dtype=np.float32)
    if (obs_table.shape[1], cmdp.n_actions) != (model.obs_dim, model.n_actions):
        raise ValueError(
            f"{env_id} has obs_dim={obs_table.shape[1]} and {cmdp.n_actions} actions; the DPT expects "
            f"obs_dim={model.obs_dim} and {model.n_actions}"
        )
    env = TabularVecEnv(cmdp, n_envs, seed=int(seed), obs_table=obs_table, max_steps=int(cmdp.horizon))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 13]))
    L = model.context_len
    dev = model.device
    # ring buffers of embedded context tokens, one per copy.  DPT is permutation-invariant over its
    # context, so slot order is irrelevant; copies step in lockstep, so the filled slots are the same
    # prefix for all of them and no padding mask is needed
    d_model = int(model.config["d_model"])
    c_emb = th.zeros(n_envs, L, d_model, device=dev)
    c_proj = th.zeros(n_envs, L, 3 * d_model, device=dev)  # their first-layer projections
    labels = dict(method=str(method), env_id=str(env_id), task=int(task), seed=int(seed))
    rows: list[dict[str, Any]] = []
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(positive_int("torch_threads", torch_threads))
    model.eval()
    t0 = time.perf_counter()
    try:
        with th.inference_mode():  # every state's query token, embedded and projected once
            obs_t = th.as_tensor(obs_table, device=dev)
            q_emb_table = model.embed_query(obs_t)
            q_proj_table = model.context_projections(q_emb_table)
        env.reset()
        n_seen = 0
        for it in range(n_iterations):
            returns, lengths, successes = [], [], []
            for _ in range(n_steps):
                s = th.as_tensor(env.states, device=dev)
                q = obs_t[s]
                with th.inference_mode():
                    filled = min(n_seen, L)
                    logits = model.query_logits(
                        q_emb_table[s], c_emb[:, :filled], c_proj[:, :filled], q_proj_table[s]
                    ).double()
                if greedy:
                    actions = logits.argmax(1).cpu().numpy()
                else:
                    cdf = th.softmax(logits, 1).cumsum(1).cpu().numpy()
                    u = rng.random(n_envs)[:, None] * cdf[:, -1:]
                    actions = np.minimum((cdf <= u).sum(1), model.n_actions - 1)
                new_obs, reward, done, infos = env.step(actions)
                assert isinstance(new_obs, np.ndarray)  # TabularVecEnv observations are arrays
                next_o = new_obs.copy()
                for i in np.flatnonzero(done).tolist():
                    next_o[i] = infos[i]["terminal_observation"]
                    returns.append(float(infos[i]["episode"]["r"]))
                    lengths.append(int(infos[i]["episode"]["l"]))
                    if "is_success" in infos[i]:
                        successes.append(bool(infos[i]["is_success"]))
                with th.inference_mode():
                    token = model.tokens(
                        q[:, None],
                        th.as_tensor(actions, device=dev)[:, None],
                        th.as_tensor(reward, dtype=th.float32, device=dev)[:, None],
                        th.as_tensor(next_o, dtype=th.float32, device=dev)[:, None],
                    )
                    emb = model.embed(token)
                    c_emb[:, n_seen % L] = emb[:, 0]
                    c_proj[:, n_seen % L] = model.context_projections(emb)[:, 0]
                n_seen += 1
            n = len(returns)
            rows.append(
                dict(
                    iteration=it + 1,
                    timesteps=(it + 1) * n_steps * n_envs,
                    ep_rew_mean=float(np.mean(returns)) if n else np.nan,
                    ep_len_mean=float(np.mean(lengths)) if n else np.nan,
                    success_rate=float(np.mean(successes)) if successes else np.nan,
                    n_episodes=n,
                    wall_time=time.perf_counter() - t0,
                    **labels,
                )
            )
    finally:
        th.set_num_threads(old_threads)
    frame = pd.DataFrame(rows, columns=list(CURVE_COLUMNS))
    dtypes = dict(iteration="int64", timesteps="int64", n_episodes="int64", task="int64", seed="int64")
    dtypes.update({c: "float64" for c in ("ep_rew_mean", "ep_len_mean", "success_rate", "wall_time")})
    return frame.astype(dtypes)

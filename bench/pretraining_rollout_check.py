"""Do the two engines' Algorithm 2 step a drawn world alike?  Rollout statistics at one fixed policy.

For one family, variant, source task and seed: draw one world ``M̂_i`` of the task from its source (the grid's own
method plug-in's sources), take the seed's initial policy (SB3's ``PPO(seed=seed)`` weights; ``--policy``: a
trained policy's), and collect ``--rollouts`` rollouts of ``n_steps`` frames in that world with each engine, each
from new episodes as Algorithm 2 starts them: SB3's path (:class:`~cfb_sb3.pretrained_ppo.algorithm.TaskWorldVecEnv` and
``PPO.collect_rollouts``, as :class:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO` pretrains) and the batched
engine's (:class:`~cfb_sb3.batched.pretraining.SourceWorlds` and
:class:`~cfb_sb3.batched.rollout.RolloutCollector`, as :func:`~cfb_sb3.batched.pretraining.pretrain_ppo_batch`
pretrains).  The policy is frozen and the world fixed, so any difference is the stepping's: per rollout the
mean reward per frame (truncation-bootstrapped, what PPO trains on), episode starts per frame, the mean GAE
return target, the number of episodes that ended, their mean return and length.  Printed as a table: each
engine's mean over rollouts with its standard error and the difference in standard errors (``z``)::

    OMP_NUM_THREADS=1 python bench/pretraining_rollout_check.py --family go-to-door --rollouts 400
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

#: the episode time limit of Algorithm 2's drawn worlds (Table 2; both engines' default)
MAX_STEPS = 512
NAMES = (
    "reward per frame",
    "episode starts per frame",
    "GAE return target",
    "episodes ended",
    "episode return",
    "episode length",
)


def sb3_rollouts(model, env, n_rollouts: int, n_steps: int) -> np.ndarray:
    """``(n_rollouts, 6)`` statistics of SB3's rollouts in the world the env holds."""
    model._setup_learn(10**12, None)
    callback = model._init_callback(None)
    out = []
    for _ in range(n_rollouts):
        model._last_obs = env.reset()  # new episodes, as PretrainedPPO.learn starts each update's rollout
        model._last_episode_starts = np.ones(env.num_envs, dtype=bool)
        model.ep_info_buffer.clear()
        model.collect_rollouts(env, callback, model.rollout_buffer, n_rollout_steps=n_steps)
        buffer = model.rollout_buffer
        returns = [e["r"] for e in model.ep_info_buffer]
        lengths = [e["l"] for e in model.ep_info_buffer]
        out.append(_row(buffer.rewards, buffer.episode_starts, buffer.returns, np.asarray(returns), np.asarray(lengths)))
    return np.asarray(out)


def batched_rollouts(policy_state, obs_table, world_model, n_rollouts: int, n_steps: int, seed: int) -> np.ndarray:
    """``(n_rollouts, 6)`` statistics of the batched engine's rollouts in ``world_model``."""
    import torch as th

    from cfb_sb3.batched.adaptation import hidden_layers
    from cfb_sb3.batched.pretraining import SourceWorlds
    from cfb_sb3.batched.policy import StackedActorCritic
    from cfb_sb3.batched.rollout import RolloutCollector
    from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS

    gamma, gae_lambda = TABLE2_PPO_KWARGS["gamma"], TABLE2_PPO_KWARGS["gae_lambda"]
    n_s, obs_dim = obs_table.shape
    n_x = int(world_model.n_actions)
    net = StackedActorCritic(1, obs_dim, n_x, hidden_layers(TABLE2_POLICY_KWARGS))
    net.load_state_dict(0, policy_state)
    world = SourceWorlds(1, n_s, n_x, 1, MAX_STEPS)
    world.set_world(0, world_model, None)
    log_probs, values = net.tables(th.as_tensor(obs_table[None], dtype=th.float32))
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_rollouts):
        collector = RolloutCollector(world, [rng], gamma)  # new episodes, as pretrain_ppo_batch starts each update
        rollout, episodes = collector.collect(log_probs.numpy(), values.numpy(), n_steps)
        _, returns = rollout.advantages_and_returns(gamma, gae_lambda)
        ((ep_returns, ep_lengths, _),) = episodes.per_learner(1, 1)
        out.append(_row(rollout.rewards, rollout.episode_starts, returns, ep_returns, ep_lengths))
    return np.asarray(out)


def _row(rewards, starts, returns, ep_returns: np.ndarray, ep_lengths: np.ndarray) -> list[float]:
    nan = float("nan")
    return [
        float(np.mean(rewards)),
        float(np.mean(starts)),
        float(np.mean(returns)),
        float(ep_returns.size),
        float(ep_returns.mean()) if ep_returns.size else nan,
        float(ep_lengths.mean()) if ep_lengths.size else nan,
    ]


def table(sb3: np.ndarray, batched: np.ndarray) -> str:
    lines = ["| statistic | SB3 | batched | difference (z) |", "|---|---:|---:|---:|"]
    for i, name in enumerate(NAMES):
        a, b = sb3[:, i][~np.isnan(sb3[:, i])], batched[:, i][~np.isnan(batched[:, i])]
        se_a, se_b = a.std(ddof=1) / np.sqrt(a.size), b.std(ddof=1) / np.sqrt(b.size)
        z = (a.mean() - b.mean()) / np.hypot(se_a, se_b)
        lines.append(f"| {name} | {a.mean():+.4f} ± {se_a:.4f} | {b.mean():+.4f} ± {se_b:.4f} | {z:+.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--family", default="go-to-door", choices=["pick-up-key", "go-to-door", "go-to-goal"])
    p.add_argument("--variant", default="causal", choices=["causal", "oracle", "naive", "causal_mean"])
    p.add_argument("--task", type=int, default=0, help="source task index")
    p.add_argument("--seed", type=int, default=0, help="the seed of the sources and the initial policy")
    p.add_argument("--world-seed", type=int, default=5, help="seed of the one world drawn")
    p.add_argument("--rollouts", type=int, default=200, help="rollouts per engine")
    p.add_argument("--n-steps", type=int, default=512)
    p.add_argument("--policy", default=None, help="an SB3 PPO zip whose policy to freeze (default: the seed's initial one)")
    args = p.parse_args(argv)
    import torch as th

    import cfb_sb3  # noqa: F401  (registers the Windy envs)
    from cfb_sb3.experiments.methods import _sources
    from cfb_sb3.experiments.spec import load_spec
    from cfb_sb3.pretrained_ppo.algorithm import PretrainedPPO

    th.set_num_threads(1)
    sources, obs_tables = _sources(load_spec(args.family), args.variant, args.seed)
    model = PretrainedPPO(
        "MlpPolicy", sources, obs_tables, draw="task", seed=args.seed, n_steps=args.n_steps, max_steps=MAX_STEPS
    )
    env = model.env
    world_model = env.draw_world(args.task, np.random.default_rng(args.world_seed))
    env.set_world(args.task, world_model)
    obs_table = np.asarray(obs_tables[args.task], dtype=np.float32)
    if args.policy is not None:
        from stable_baselines3 import PPO

        model.policy.load_state_dict(PPO.load(args.policy, device="cpu").policy.state_dict())
    state = {k: v.clone() for k, v in model.policy.state_dict().items()}
    batched = batched_rollouts(state, obs_table, world_model, args.rollouts, args.n_steps, args.world_seed + 1)
    sb3 = sb3_rollouts(model, env, args.rollouts, args.n_steps)
    policy = f"the policy of {args.policy}" if args.policy else "the seed's initial policy"
    print(
        f"{args.family}, {args.variant}, source task {args.task}, seed {args.seed}: one drawn world "
        f"({world_model.n_states} states), {policy}, {args.rollouts} rollouts of {args.n_steps} frames per engine\n"
    )
    print(table(sb3, batched))
    return 0


if __name__ == "__main__":
    sys.exit(main())

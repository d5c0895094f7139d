"""Bring your own data: logs of a slippery-CliffWalking expert who feels the ice (the guide: docs/own_data.md).

Gymnasium's ``CliffWalking-v1`` with ``is_slippery=True`` (gymnasium 1.x): each move is carried out
as intended, or rotated a quarter turn to either side, with probability 1/3 each (the *slip*).
Stepping into the cliff costs −100 and puts the agent back on the start cell; the episode goes on
(it does not terminate).  Every other step costs −1; reaching the goal ends the episode.

The demonstrator *feels the slip before it moves* (the hidden confounder ``U``) and picks the action
that the slip will turn into the move it wants.  Its logs therefore show pressing down or right on
the cliff edge moving safely along it (in truth each falls one time in three): risky moves look
safe.  A learner that reads the logs as interventional (the naive plug-in model) walks the edge and
falls; the counterfactual bootstrap bounds what the logs cannot tell (Manski bounds), samples worlds
inside the bounds and learns by acting in them.

Steps (each prints what it found):

1. the ground truth (for the evaluation only; a user has just the logs): gymnasium's ``env.P`` as a structural model
   in one call (:func:`cfb_sb3.cmdp_from_toy_text`), and the demonstrator;
2. the logs, collected by running gymnasium's env, as a pandas DataFrame with the columns
   :data:`cfb_sb3.identification.bounds.DATA_COLUMNS`, then as an :class:`~cfb_sb3.ObservationalDataset`
   (validated), a CSV file and a Minari dataset;
3. the assumption checks: pairs ``(s, s')`` whose rewards reject the transition reward model, and the
   potential reward model's fit;
4. Manski bounds, posterior samplers and the naive model; exact planning in each, with the
   value each learner believes and the true value of its plan;
5. a posterior env (:class:`~cfb_sb3.PosteriorCMDPEnv`) and the real env, checked against the exact values;
6. causal and naive pretrained PPO (:func:`cfb_sb3.pretrained_ppo.pretrain.pretrain_ppo`), evaluated exactly;
7. the planning results over several data seeds.

``python examples/own_data_cliffwalking.py`` runs all of it (minutes); ``--fast`` is a smoke test
(seconds) with less data and a few PPO iterations, whose numbers differ from the guide's.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

from cfb_sb3 import NaiveModel, ObservationalDataset, PosteriorCMDPEnv, PosteriorSampler, TabularCMDP, TabularModel
from cfb_sb3 import cmdp_from_toy_text, manski_bounds, sense_confounder
from cfb_sb3.core.cmdp import evaluate_policy, plan_optimal_policy
from cfb_sb3.data.demonstrator import Demonstrator, default_demonstrator
from cfb_sb3.identification.bounds import DATA_COLUMNS
from cfb_sb3.common.policies import action_probabilities
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

ENV_ID = "CliffWalking-v1"
#: CliffWalking-v1 has no time limit of its own; the logs and every learner use this one
HORIZON = 100
#: discount of planning and PPO (Table 2); the values printed are undiscounted episode returns
GAMMA = 0.99
N_STATES, N_ACTIONS, N_SLIPS = 48, 4, 3
START, GOAL = 36, 47
REWARD_RANGE = (-100.0, -1.0)
#: the slip U: index of the outcome in ``env.P[s][a]``, which gymnasium lists as (a − 1) % 4, a, (a + 1) % 4
SLIPS = ("a quarter turn anticlockwise", "none", "a quarter turn clockwise")
ACTIONS = "^>v<"  # gymnasium's 0 up, 1 right, 2 down, 3 left
#: the learner worlds: how each is built from the dataset (see docs/own_data.md)
WORLDS = {
    "naive": "plug-in model: observational p(s' | x, s), r(s, x) used as interventional",
    "causal": 'manski_bounds(data): support="observed", reward_model="transition" (the defaults)',
    "causal-manski": 'manski_bounds(data, reward_model="manski"): Eqs. 7-8 rewards',
    "causal-all": 'manski_bounds(data, support="all"): assumption-free support',
    "causal-lower": 'both, and PosteriorSampler(..., unseen_reward="lower"): the unexplained mass earns a = -100',
}


def make_env(**kwargs: Any) -> gym.Env:
    """Gymnasium's slippery CliffWalking with our time limit."""
    return gym.make(ENV_ID, is_slippery=True, max_episode_steps=HORIZON, **kwargs)


# ----------------------------------------------------------------------------- 1. the ground truth
def true_world(horizon: int = HORIZON, gamma: float = GAMMA) -> TabularCMDP:
    """Gymnasium's own transition tables as a structural model; the slip ``U`` is the outcome index in ``env.P[s][a]``.

    :func:`cfb_sb3.cmdp_from_toy_text` makes ``U`` gymnasium's random draw of the step; every action here lists
    three equally likely outcomes, so ``U`` is the outcome index (:data:`SLIPS`).  For the evaluation only: a user
    holding logs does not have it.
    """
    world = cmdp_from_toy_text(make_env(), horizon=horizon, gamma=gamma, reward_range=REWARD_RANGE)
    if (world.n_states, world.n_actions, world.n_confounders) != (N_STATES, N_ACTIONS, N_SLIPS):
        raise RuntimeError(f"expected (S, X, U) = {(N_STATES, N_ACTIONS, N_SLIPS)}, got {world.next_state.shape}")
    if not np.allclose(world.wind_probs, 1.0 / N_SLIPS):
        raise RuntimeError(f"expected {N_SLIPS} equally likely slips in every state, got {world.wind_probs[0]}")
    return world


def make_demonstrator(world: TabularCMDP, cautious_fraction: float = 0.3, epsilon: float = 0.02) -> Demonstrator:
    """70% "bold" episodes (the optimal policy given the slip), 30% "cautious" (the slip-blind optimum), ε random."""
    return default_demonstrator(world, cautious_fraction=cautious_fraction, epsilon=epsilon)


def confounded_value(world: TabularCMDP, policy: np.ndarray) -> float:
    """Exact undiscounted return of a policy that sees the slip, (S, U, X) action probabilities."""
    value = np.zeros(world.n_states)
    for _ in range(int(world.horizon)):
        q = world.reward_fn + value[world.next_state]  # (S, X, U)
        value = np.einsum("su,sux,sxu->s", world.wind_probs, policy, q)
        value[world.terminal] = 0.0
    return float(world.initial @ value)


def expected_falls(world: TabularCMDP, demonstrator: Demonstrator) -> float:
    """Exact expected number of falls per episode of the demonstrator (mixture of its types)."""
    fall = world.reward_fn == REWARD_RANGE[0]  # (S, X, U)
    total = 0.0
    for weight, policy in zip(demonstrator.weights, demonstrator.policies, strict=True):
        visits = world.visitation(policy)  # expected decisions per state and episode
        total += weight * float(np.einsum("s,su,sux,sxu->", visits, world.wind_probs, policy, fall))
    return total


def edge_table(edge_rows: pd.DataFrame, world: TabularCMDP) -> pd.DataFrame:
    """Per action on the cliff edge: logged steps, the share that moved one cell right or fell, and the truth."""
    T, _ = world.interventional()
    cell = 30  # any edge cell: the slip works the same along the edge
    rows = []
    for action, group in edge_rows.groupby("action"):
        rows.append(
            {
                "action": ACTIONS[int(action)],
                "rows": len(group),
                "logged right": float((group["next_state"] == group["state"] + 1).mean()),
                "true right": T[cell, int(action), cell + 1],
                "logged fall": float((group["reward"] == REWARD_RANGE[0]).mean()),
                "true fall": T[cell, int(action), START],
            }
        )
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- 2. the logs
def sense_slip(env: gym.Env, state: int) -> int:
    """The slip of the coming step, as the expert feels it: the outcome gymnasium's next draw will pick.

    :func:`cfb_sb3.sense_confounder` reads the uniform number ``CliffWalkingEnv.step`` will draw and restores the
    generator, so it senses ``U`` without changing it (the probabilities are 1/3 each for every action: the slip
    does not depend on the action).
    """
    return sense_confounder(env, state)


def collect_logs(world: TabularCMDP, demonstrator: Demonstrator, n_episodes: int, seed: int) -> pd.DataFrame:
    """Run the demonstrator in gymnasium's env and log one row per step, as a user's logger would."""
    return collect_logs_and_slips(world, demonstrator, n_episodes, seed)[0]


def collect_logs_and_slips(
    world: TabularCMDP, demonstrator: Demonstrator, n_episodes: int, seed: int
) -> tuple[pd.DataFrame, np.ndarray]:
    """:func:`collect_logs`, and the sensed slip of every row (diagnostics: no learner sees it)."""
    env = make_env()
    # the demonstrator's own randomness (type, ε-actions); not default_rng(seed): that is the env's stream, and the
    # expert's "random" actions would then be tied to the slip draw by draw
    rng = np.random.default_rng([seed, 1])
    rows: list[tuple[Any, ...]] = []
    slips: list[int] = []
    for episode in range(n_episodes):
        state, _ = env.reset(seed=seed if episode == 0 else None)
        kind = demonstrator.draw_type(rng)
        for t in range(HORIZON):
            slip = sense_slip(env, state)
            action = demonstrator.act(state, slip, rng, kind)
            nxt, reward, terminated, truncated, _ = env.step(action)
            if nxt != world.next_state[state, action, slip]:
                raise RuntimeError(f"gymnasium moved {state} -{action}-> {nxt}, the sensed slip {slip} said otherwise")
            rows.append((0, episode, t, state, action, float(reward), int(nxt), bool(terminated), bool(truncated)))
            slips.append(slip)
            if terminated or truncated:
                break
            state = int(nxt)
    env.close()
    return pd.DataFrame(rows, columns=list(DATA_COLUMNS)), np.asarray(slips, dtype=np.int64)


@contextlib.contextmanager
def _minari_datasets_path(folder: Path) -> Iterator[None]:
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(folder)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def minari_round_trip(data: ObservationalDataset, folder: Path, dataset_id: str = "cfb/cliffwalking-slippery-v0") -> bool:
    """Write the dataset to Minari under ``folder`` and read it back; False if Minari is not installed."""
    try:
        import minari  # noqa: F401  (only whether it is installed)
    except ImportError:
        print("  (minari is not installed: pip install 'minari[hdf5]' to try the Minari round trip)")
        return False
    with _minari_datasets_path(folder):
        description = "slippery CliffWalking, slip-sensing expert"
        stored = data.to_minari(dataset_id, overwrite=True, author="cfb-sb3 example", description=description)
        back = ObservationalDataset.from_minari(dataset_id)
    if back != data:
        raise RuntimeError("the Minari round trip changed the dataset")
    print(f"  Minari dataset {dataset_id!r}: {stored.total_episodes} episodes, {stored.total_steps} steps, read back equal")
    return True


# ----------------------------------------------------------------------------- 4. learner worlds
def learner_worlds(data: ObservationalDataset, seed: int) -> dict[str, Any]:
    """The naive model and four posterior samplers over the same data (keys of :data:`WORLDS`)."""
    lower = manski_bounds(data, reward_model="manski", support="all")
    return {
        "naive": NaiveModel.from_dataset(data),
        "causal": PosteriorSampler(manski_bounds(data), seed=seed),
        "causal-manski": PosteriorSampler(manski_bounds(data, reward_model="manski"), seed=seed),
        "causal-all": PosteriorSampler(manski_bounds(data, support="all"), seed=seed),
        "causal-lower": PosteriorSampler(lower, seed=seed, unseen_reward="lower"),
    }


def exact_return(policy: np.ndarray, model: TabularModel) -> float:
    """Undiscounted expected episode return of ``policy`` ((S, X) probabilities) in ``model``, exactly."""
    return evaluate_policy(policy, model.transition, model.reward, model.initial, HORIZON, 1.0)


def believed_return(policy: np.ndarray, source: Any, n_draws: int, seed: int) -> tuple[float, float]:
    """What a learner world believes ``policy`` earns: its exact return averaged over ``n_draws`` draws (Eq. 4).

    :return: the mean and its standard error over the draws (0 for a fixed model: the naive one, the truth).
    """
    rng = np.random.default_rng([seed, 2])  # a stream of its own (the envs seeded with `seed` use default_rng(seed))
    draws = [source.sample(rng) for _ in range(n_draws if isinstance(source, PosteriorSampler) else 1)]
    values = np.array([exact_return(policy, m) for m in draws])
    return float(values.mean()), float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def plan(source: Any) -> np.ndarray:
    """The optimal deterministic policy of a learner world's expected model (one-hot (S, X))."""
    model = source.mean_model()
    return plan_optimal_policy(model.transition, model.reward, HORIZON, GAMMA)


def render(policies: dict[str, np.ndarray]) -> str:
    """The greedy actions of several policies on the 4 × 12 grid, side by side (C cliff, G goal)."""
    blocks = []
    for name, policy in policies.items():
        greedy = np.asarray(policy).argmax(-1)
        lines = [name.ljust(24)]
        for row in range(4):
            cells = []
            for col in range(12):
                s = row * 12 + col
                cells.append("G" if s == GOAL else "C" if row == 3 and 0 < col < 11 else ACTIONS[greedy[s]])
            lines.append(" ".join(cells).ljust(24))
        blocks.append(lines)
    return "\n".join("   ".join(parts).rstrip() for parts in zip(*blocks, strict=True))


def start_cell_report(world: TabularCMDP, sampler: PosteriorSampler, plans: dict[str, np.ndarray]) -> str:
    """At the start cell: the default world's expected reward and chance of leaving upwards, per action, against the truth."""
    T, R = world.interventional()
    mean = sampler.mean_model()
    up = START - 12
    bounds: Any = sampler.bounds  # dense bounds (48 states)
    g = bounds.landing_reward[START, START]
    lines = [f"  at the start cell ({START}): g({START}, {START}) = {g:.2f} in the data (a bump costs -1, a fall -100)"]
    lines.append("    action      true R   causal R   true P(up)   causal P(up)")
    for a, arrow in enumerate(ACTIONS):
        true, model = f"{R[START, a]:11.2f} {mean.reward[START, a]:10.2f}", f"{T[START, a, up]:12.2f}"
        lines.append(f"    {arrow:6s} {true} {model} {mean.transition[START, a, up]:14.2f}")
    lines.append("    plans at the start: " + ", ".join(f"{k} {ACTIONS[int(p[START].argmax())]}" for k, p in plans.items()))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- 5. envs, Monte Carlo
def rollout_return(env: gym.Env, policy: np.ndarray, n_episodes: int, seed: int) -> tuple[float, float]:
    """Mean and standard error of the episode return of a deterministic tabular policy in ``env``."""
    greedy = np.asarray(policy).argmax(-1)
    returns = []
    for episode in range(n_episodes):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        total, done = 0.0, False
        while not done:
            state = int(info["state"]) if "state" in info else int(obs)
            obs, reward, terminated, truncated, info = env.step(int(greedy[state]))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    values = np.asarray(returns)
    return float(values.mean()), float(values.std(ddof=1) / np.sqrt(len(values)))


# ----------------------------------------------------------------------------- 7. over data seeds
def planning_over_seeds(world: TabularCMDP, demonstrator: Demonstrator, n_episodes: int, seeds: Sequence[int]) -> pd.DataFrame:
    """One row per data seed: the true return of each learner world's plan."""
    rows = []
    for seed in seeds:
        data = ObservationalDataset.from_dataframe(
            collect_logs(world, demonstrator, n_episodes, seed), N_STATES, N_ACTIONS, REWARD_RANGE
        )
        row: dict[str, Any] = {"seed": seed}
        for name, source in learner_worlds(data, seed).items():
            row[name] = world.evaluate(plan(source), gamma=1.0)
        rows.append(row)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- main
def main(
    fast: bool = False,
    seed: int = 0,
    n_episodes: int | None = None,
    ppo_iterations: int | None = None,
    ppo_worlds: Sequence[str] | None = None,
    n_seeds: int | None = None,
    cautious_fraction: float = 0.3,
    out_dir: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Run the guide's steps; return the measured numbers (the test checks them).

    :param fast: small sizes for a smoke test (numbers differ from the guide's).
    :param seed: seed of the logs, the samplers and PPO.
    :param n_episodes: demonstrations (default 2,000; 400 with ``fast``).
    :param ppo_iterations: PPO iterations of 512 frames per learner world (default 300, Table 2; 2 with ``fast``).
    :param ppo_worlds: the worlds PPO learns in: keys of :data:`WORLDS` and ``"truth"`` (default naive, causal, truth).
    :param n_seeds: data seeds of step 7 (default 6; 0 with ``fast``, which skips it).
    :param cautious_fraction: share of the demonstrator's episodes played slip-blind (the coverage of the safe route).
    :param out_dir: where the CSV and the Minari dataset go (default: a temporary folder, removed at the end).
    """
    n_episodes = (400 if fast else 2000) if n_episodes is None else int(n_episodes)
    ppo_iterations = (2 if fast else 300) if ppo_iterations is None else int(ppo_iterations)
    if ppo_worlds is None:
        ppo_worlds = ("naive", "causal") if fast else ("naive", "causal", "truth")
    n_seeds = (0 if fast else 6) if n_seeds is None else int(n_seeds)
    n_draws, n_rollouts = (50, 300) if fast else (200, 2000)
    ppo_worlds = list(ppo_worlds)
    unknown = [w for w in ppo_worlds if w not in (*WORLDS, "truth")]
    if unknown:
        raise ValueError(f"unknown ppo_worlds {unknown}; expected some of {[*WORLDS, 'truth']}")
    results: dict[str, Any] = {"n_episodes": n_episodes, "seed": seed}
    started = time.perf_counter()

    print(f"1. the world: {ENV_ID}(is_slippery=True), {HORIZON}-step limit; slips: {', '.join(SLIPS)} (1/3 each)")
    world = true_world()
    truth = TabularModel.from_cmdp(world)
    demonstrator = make_demonstrator(world, cautious_fraction=cautious_fraction)
    optimum = world.optimal_policy()
    results["optimum"] = world.evaluate(optimum, gamma=1.0)
    types = zip(demonstrator.names, demonstrator.policies, strict=True)
    results["expert"] = {name: confounded_value(world, policy) for name, policy in types}
    print(f"  the slip-blind optimum truly earns {results['optimum']:.2f} per episode (exact)")
    print(
        "  the demonstrator types, exact: "
        + ", ".join(f"{n} {v:.2f}" for n, v in results["expert"].items())
        + " ('bold' feels the slip, 'cautious' plays the slip-blind optimum)"
    )

    print(f"\n2. the logs: {n_episodes} episodes through gymnasium's env, one row per step")
    frame = collect_logs(world, demonstrator, n_episodes, seed)
    data = ObservationalDataset.from_dataframe(
        frame,
        n_states=N_STATES,
        n_actions=N_ACTIONS,
        reward_range=REWARD_RANGE,
        env_id=ENV_ID,
        horizon=HORIZON,
        seed=seed,
        extra={"is_slippery": True, "demonstrator": f"bold (feels the slip), {cautious_fraction:.0%} cautious, 2% random"},
    )
    returns = frame.groupby("episode")["reward"].sum()
    edge = (frame["state"] >= 25) & (frame["state"] <= 34)  # the cliff edge: row 2, columns 1-10
    results["data"] = {
        "rows": len(data),
        "episodes": data.n_episodes,
        "mean_return": float(returns.mean()),
        "mean_return_se": float(returns.std(ddof=1) / np.sqrt(len(returns))),
        "falls": int((frame["reward"] == -100).sum()),
        "falls_se": float((frame["reward"] == -100).groupby(frame["episode"]).sum().std(ddof=1) * np.sqrt(n_episodes)),
        "falls_expected": expected_falls(world, demonstrator) * n_episodes,
        "edge": edge_table(frame[edge], world),
    }
    mixture = float(np.dot(demonstrator.weights, list(results["expert"].values())))
    d = results["data"]
    print(
        f"  {d['rows']} rows, {d['episodes']} episodes, {d['falls']} falls into the cliff (exact: {d['falls_expected']:.1f})"
    )
    print(f"  mean episode return {d['mean_return']:.2f} ± {d['mean_return_se']:.2f} (exact: {mixture:.2f})")
    print("  on the cliff edge (row 2, columns 1-10), per action: how often a logged step moved one cell right, or fell")
    print("  " + d["edge"].to_string(index=False, float_format=lambda v: f"{v:.3f}").replace("\n", "\n  "))
    with contextlib.ExitStack() as stack:
        folder = Path(out_dir) if out_dir is not None else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        csv = data.save(folder / "cliffwalking_demos.csv")
        if ObservationalDataset.load(csv) != data:
            raise RuntimeError("the CSV round trip changed the dataset")
        print(f"  {data!r}\n  CSV {csv}: read back equal")
        results["minari"] = minari_round_trip(data, folder / "minari")

    print("\n3. the assumption check: landing pairs whose rewards differ (they reject reward_model='transition')")
    conflicts = data.landing_reward_conflicts()
    results["conflicts"] = [(int(r.state), int(r.next_state)) for r in conflicts.itertuples()]
    print("  none" if conflicts.empty else conflicts.to_string(index=False))
    try:  # the stronger reward model: a potential difference plus a step cost (and terminal landing rewards)
        fit = manski_bounds(data, reward_model="potential").potential_fit
        results["potential"] = f"accepted (residual {fit.residual:.3g})" if fit is not None else "accepted"
    except ValueError as exc:
        results["potential"] = f"rejected: {exc}"
    print(f"  reward_model='potential': {results['potential']}")

    print("\n4. learner worlds from the data, exact planning in each (believed: the world's own exact value)")
    worlds = learner_worlds(data, seed)
    plans = {name: plan(source) for name, source in worlds.items()}
    rows = [{"learner world": "slip-blind optimum", "believed": np.nan, "± (draws)": np.nan, "true": results["optimum"]}]
    for name, policy in plans.items():
        believed, se = believed_return(policy, worlds[name], n_draws, seed)
        rows.append({"learner world": name, "believed": believed, "± (draws)": se, "true": world.evaluate(policy, gamma=1.0)})
    table = pd.DataFrame(rows)
    results["planning"] = {r["learner world"]: (r["believed"], r["± (draws)"], r["true"]) for r in rows[1:]}
    for name, how in WORLDS.items():
        print(f"  {name:14s} {how}")
    print(table.to_string(index=False, float_format=lambda v: f"{v:9.2f}"))
    print(render({"slip-blind optimum": optimum, **{k: plans[k] for k in ("naive", "causal", "causal-manski")}}))
    print(start_cell_report(world, worlds["causal"], plans))

    print("\n5. a posterior env and the real env agree with the exact values (Monte Carlo, greedy plans)")
    mc_world = "causal-manski"
    posterior_env = PosteriorCMDPEnv(worlds[mc_world], max_steps=HORIZON, seed=seed)
    mc_believed = rollout_return(posterior_env, plans[mc_world], n_rollouts, seed)
    real_env = make_env()
    mc_true = rollout_return(real_env, plans[mc_world], n_rollouts, seed)
    real_env.close()
    results["monte_carlo"] = {"world": mc_world, "posterior_env": mc_believed, "real_env": mc_true}
    believed, se, true = results["planning"][mc_world]
    print(f"  {mc_world} plan in PosteriorCMDPEnv (a fresh world per episode): {mc_believed[0]:.2f} ± {mc_believed[1]:.2f}")
    print(f"     exact, averaged over {n_draws} draws: {believed:.2f} ± {se:.2f}")
    print(f"  the same plan in gymnasium's {ENV_ID}: {mc_true[0]:.2f} ± {mc_true[1]:.2f}; exact: {true:.2f}")

    print(f"\n6. pretrained PPO (Table 2, {ppo_iterations} iterations of 512 frames) in: {', '.join(ppo_worlds) or 'none'}")
    obs_table = np.eye(N_STATES, dtype=np.float32)
    results["ppo"] = {}
    for name in ppo_worlds:
        source = FixedModelSource(truth) if name == "truth" else worlds[name]
        t0 = time.perf_counter()
        model = pretrain_ppo(source, obs_table, n_iterations=ppo_iterations, max_steps=HORIZON, seed=seed)
        policy = action_probabilities(model, obs_table)
        believed, _ = believed_return(policy, source, n_draws, seed)
        true = world.evaluate(policy, gamma=1.0)
        results["ppo"][name] = (believed, true)
        print(f"  PPO in {name:14s} believes {believed:9.2f}, truly earns {true:9.2f} ({time.perf_counter() - t0:.0f} s)")

    if n_seeds > 0:
        print(f"\n7. the true return of each world's plan over {n_seeds} data seeds of {n_episodes} episodes")
        per_seed = planning_over_seeds(world, demonstrator, n_episodes, range(n_seeds))
        results["over_seeds"] = per_seed
        print(per_seed.to_string(index=False, float_format=lambda v: f"{v:9.2f}"))
        summary = per_seed.drop(columns="seed").agg(["median", "min", "max"])
        print(summary.to_string(float_format=lambda v: f"{v:9.2f}"))
    print(f"\ndone in {time.perf_counter() - started:.0f} s")
    return results


def _parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="smoke-test sizes (seconds; numbers differ from the guide)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the logs, samplers and PPO")
    parser.add_argument("--episodes", type=int, default=None, help="demonstrations (default 2000; 400 with --fast)")
    parser.add_argument("--ppo-iterations", type=int, default=None, help="PPO iterations (default 300; 2 with --fast)")
    parser.add_argument(
        "--ppo-worlds", default=None, help=f"comma-separated, of {[*WORLDS, 'truth']}, or none (default naive,causal,truth)"
    )
    parser.add_argument("--seeds", type=int, default=None, help="data seeds of step 7 (default 6; 0 with --fast)")
    parser.add_argument(
        "--cautious-fraction", type=float, default=0.3, help="share of slip-blind demonstrations (default 0.3)"
    )
    parser.add_argument("--out", default=None, help="folder for the CSV and the Minari dataset (default: a temporary one)")
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = _parse()
    main(
        fast=args.fast,
        seed=args.seed,
        n_episodes=args.episodes,
        ppo_iterations=args.ppo_iterations,
        ppo_worlds=None if args.ppo_worlds is None else [w for w in args.ppo_worlds.split(",") if w and w != "none"],
        n_seeds=args.seeds,
        cautious_fraction=args.cautious_fraction,
        out_dir=args.out,
    )

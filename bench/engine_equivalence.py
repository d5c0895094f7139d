"""Statistical equivalence of the batched PPO engine and SB3's PPO: many runs of each, one target task.

The equivalence tests (``tests/test_batched_*.py``) pin one update to SB3's maths on the same weights, rollout
and minibatch order.  This study checks what that leaves open: that whole runs, with each engine's own random
streams, learn alike.  PPO from scratch (Table 2, 512 frames per iteration) adapts to one target task ``--runs``
times with SB3's ``adapt()`` and ``--runs`` times with ``adapt_batch`` (one batch); per run it records the area
under the learning curve (the mean ``ep_rew_mean`` over the run) and the exact undiscounted return of the final
policy in the task's true interventional model (the tabular core: no rollouts).  The engines are compared
unpaired: the difference of their means (SB3 − batched) with a 95% percentile-bootstrap interval, resampling
each engine's runs.  Acceptance: the area's interval contains 0 and is narrower than ±0.15; the final exact
return's contains 0.

SB3's runs are written as they finish (``<out>/runs/<engine>_seed<k>.csv`` and one row each in
``<out>/runs.csv``); a rerun keeps what is done, so the study may span sessions.  The batched runs are one batch
(minutes) and are written when it ends::

    OMP_NUM_THREADS=1 nohup python bench/engine_equivalence.py --env-id WindyPickUpKey-v0 --task 0 \\
        > results/engine-equivalence/WindyPickUpKey-v0/log.txt 2>&1 &
    python bench/engine_equivalence.py --env-id WindyPickUpKey-v0 --task 0 --report   # summary.md only
    OMP_NUM_THREADS=1 python bench/engine_equivalence.py --recurrent     # RL²'s RecurrentPPO (Table 3), ~20 core-h
    OMP_NUM_THREADS=1 python bench/engine_equivalence.py --recurrent --rl2-setting fig   # 2 epochs x 128, ~2 core-h
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

RUN_COLUMNS = [
    "engine",
    "seed",
    "task",
    "iterations",
    "area",
    "final_return_10pct",
    "final_return_exact",
    "final_success_10pct",
    "seconds",
]


def exact_final_return(policy, env_id: str, task: int) -> float:
    """The exact undiscounted return of an SB3 policy in the target task's true interventional model."""
    from cfb_sb3.common.evaluation import policy_table
    from cfb_sb3.windy.tasks import compile_task

    cmdp = compile_task(env_id, int(task), domain="target")
    table = policy_table(policy, np.asarray(cmdp.obs_table, dtype=np.float32))
    return float(cmdp.evaluate(table, gamma=1.0))


def run_row(engine: str, seed: int, task: int, curve: pd.DataFrame, final: float, seconds: float) -> dict:
    tail = curve.iloc[-max(1, len(curve) // 10) :]
    return {
        "engine": engine,
        "seed": int(seed),
        "task": int(task),
        "iterations": len(curve),
        "area": float(curve["ep_rew_mean"].mean()),
        "final_return_10pct": float(tail["ep_rew_mean"].mean()),
        "final_return_exact": final,
        "final_success_10pct": float(tail["success_rate"].mean()),
        "seconds": round(seconds, 2),
    }


def load_rows(out: Path) -> pd.DataFrame:
    """The runs done; a measure that an older version of this script did not record is read off each run's curve."""
    path = out / "runs.csv"
    if not path.is_file():
        return pd.DataFrame(columns=RUN_COLUMNS)
    rows = pd.read_csv(path)
    if "final_return_10pct" not in rows:
        finals = []
        for r in rows.itertuples():
            curve = pd.read_csv(out / "runs" / f"{r.engine}_seed{int(r.seed)}.csv")
            finals.append(float(curve["ep_rew_mean"].iloc[-max(1, len(curve) // 10) :].mean()))
        rows["final_return_10pct"] = finals
    return rows[RUN_COLUMNS]


def append_row(out: Path, row: dict) -> None:
    from cfb_sb3.experiments.io import atomic_write_csv

    done = load_rows(out)
    done = done[~((done["engine"] == row["engine"]) & (done["seed"] == row["seed"]))]  # a rerun replaces the run
    rows = pd.concat([done, pd.DataFrame([row], columns=RUN_COLUMNS)], ignore_index=True)
    atomic_write_csv(out / "runs.csv", rows.sort_values(["engine", "seed"], kind="stable"))


def run_sb3(out: Path, env_id: str, task: int, seeds: list[int], n_iterations: int) -> None:
    from cfb_sb3.common.adaptation import adapt
    from cfb_sb3.experiments.io import atomic_write_csv

    for seed in seeds:
        t0 = time.process_time()
        curve, model = adapt(None, env_id, task, seed=seed, n_iterations=n_iterations, return_model=True)
        seconds = time.process_time() - t0
        atomic_write_csv(out / "runs" / f"sb3_seed{seed}.csv", curve)
        append_row(out, run_row("sb3", seed, task, curve, exact_final_return(model.policy, env_id, task), seconds))
        print(f"sb3 seed {seed}: area {curve['ep_rew_mean'].mean():+.3f} ({seconds:.0f} CPU s)", flush=True)


def run_batched(out: Path, env_id: str, task: int, seeds: list[int], n_iterations: int) -> None:
    from stable_baselines3 import PPO

    from cfb_sb3.batched.adaptation import adapt_batch
    from cfb_sb3.experiments.io import atomic_write_csv

    if not seeds:
        return
    zips = [out / "models" / f"batched_seed{seed}.zip" for seed in seeds]
    t0 = time.process_time()
    curves = adapt_batch([None] * len(seeds), env_id, [task] * len(seeds), seeds, n_iterations, save_paths=zips)
    seconds = (time.process_time() - t0) / len(seeds)
    for seed, curve, path in zip(seeds, curves, zips, strict=True):
        atomic_write_csv(out / "runs" / f"batched_seed{seed}.csv", curve)
        final = exact_final_return(PPO.load(path, device="cpu").policy, env_id, task)
        append_row(out, run_row("batched", seed, task, curve, final, seconds))
    print(f"batched: {len(seeds)} runs, {seconds:.0f} CPU s per run", flush=True)


#: RecurrentPPO settings of the RL² study: the -paper grids' (Table 3: 30 epochs x batch 32) and the -fig grids'
#: cheaper 2 epochs x batch 128 (the same code and maths at fewer gradient steps: ~6x less SB3 time per run)
RL2_SETTINGS = {
    "table3": {"sequence_lstm": True},
    "fig": {"ppo_kwargs": {"n_epochs": 2, "batch_size": 128}, "sequence_lstm": True},
}


def rl2_spec(env_id: str, n_iterations: int, setting: str = "table3"):
    """The ``-paper`` grids' RL² adaptation on ``env_id`` (their shaping), at ``setting``'s RecurrentPPO."""
    from cfb_sb3.experiments.spec import load_spec

    spec = load_spec("pick-up-key-paper").replace(env_id=env_id, adaptation_iterations=n_iterations, engine="sb3")
    return spec.replace(method_kwargs={**spec.method_kwargs, "rl2_adaptation": RL2_SETTINGS[setting]})


def run_recurrent_sb3(out: Path, env_id: str, task: int, seeds: list[int], n_iterations: int, setting: str) -> None:
    from cfb_sb3.experiments.io import atomic_write_csv
    from cfb_sb3.experiments.methods import adapt_rl2

    spec = rl2_spec(env_id, n_iterations, setting)
    for seed in seeds:
        t0 = time.process_time()
        curve = adapt_rl2(spec, None, task, seed, "rl2")
        seconds = time.process_time() - t0
        atomic_write_csv(out / "runs" / f"sb3_seed{seed}.csv", curve)
        append_row(out, run_row("sb3", seed, task, curve, float("nan"), seconds))
        print(f"sb3 seed {seed}: area {curve['ep_rew_mean'].mean():+.3f} ({seconds:.0f} CPU s)", flush=True)


def run_recurrent_batched(out: Path, env_id: str, task: int, seeds: list[int], n_iterations: int, setting: str) -> None:
    from cfb_sb3.experiments.io import atomic_write_csv
    from cfb_sb3.experiments.methods import adapt_rl2_batch

    if not seeds:
        return
    t0 = time.process_time()
    curves = adapt_rl2_batch(rl2_spec(env_id, n_iterations, setting), [(None, task, seed) for seed in seeds], "rl2")
    seconds = (time.process_time() - t0) / len(seeds)
    for seed, curve in zip(seeds, curves, strict=True):
        atomic_write_csv(out / "runs" / f"batched_seed{seed}.csv", curve)
        append_row(out, run_row("batched", seed, task, curve, float("nan"), seconds))
    print(f"batched: {len(seeds)} runs, {seconds:.0f} CPU s per run", flush=True)


def difference(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, n_boot: int = 10_000) -> tuple[float, float, float]:
    """mean(a) − mean(b) and its unpaired 95% percentile-bootstrap interval (each sample resampled on its own)."""
    ia = rng.integers(0, len(a), size=(n_boot, len(a)))
    ib = rng.integers(0, len(b), size=(n_boot, len(b)))
    diffs = a[ia].mean(1) - b[ib].mean(1)
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return float(a.mean() - b.mean()), float(lo), float(hi)


#: the issue's acceptance rule: the area's 95% interval contains 0 and its half-width is below this
AREA_HALF_WIDTH = 0.15
#: runs per engine before a verdict is given
MIN_RUNS = 30


def report(
    out: Path, env_id: str, task: int, recurrent: bool = False, n_iterations: int | None = None, setting: str = "table3"
) -> str:
    """``summary.md``: the engines' difference per measure, with the acceptance verdict.

    The rule (fixed before the runs): **pass** if the area's interval contains 0 with a half-width below
    :data:`AREA_HALF_WIDTH` and the final exact return's (RL²: the final-10% return's) contains 0.  Containing 0
    alone rewards low power, so the table also says whether the area's interval lies inside ±0.15 (an
    equivalence margin, as a two one-sided test would read it).  Only runs of ``n_iterations`` (default: the
    most common length) are compared.
    """
    rows = load_rows(out)
    if len(rows):
        n_iterations = n_iterations or int(rows["iterations"].mode().iloc[0])
        rows = rows[rows["iterations"] == n_iterations]
    counts = rows.groupby("engine").size().to_dict()
    rl2_setting = "Table 3" if setting == "table3" else "the -fig grids' 2 epochs x batch 128"
    what = f"RecurrentPPO (RL²'s adaptation, {rl2_setting}) from scratch" if recurrent else "PPO from scratch (Table 2)"
    lines = [
        f"# Engine equivalence: {env_id}, target task {task}, {what}",
        "",
        f"runs: SB3 {counts.get('sb3', 0)}, batched {counts.get('batched', 0)}; "
        f"iterations per run: {sorted(set(rows['iterations'].astype(int)))}",
        "",
        "| measure | SB3 mean | batched mean | SB3 − batched [95% CI] | CI half-width | contains 0 |",
        "|---|---|---|---|---|---|",
    ]
    sb3, bat = rows[rows["engine"] == "sb3"], rows[rows["engine"] == "batched"]
    if len(sb3) >= 2 and len(bat) >= 2:
        rng = np.random.default_rng(0)
        verdicts = {}
        for col, name in (
            ("area", "area under the curve (mean return)"),
            ("final_return_exact", "final exact return"),
            ("final_return_10pct", "final-10% return"),
            ("final_success_10pct", "final-10% success"),
        ):
            if sb3[col].isna().all():  # RL²: an LSTM policy has no single table to evaluate exactly
                continue
            a, b = sb3[col].dropna().to_numpy(float), bat[col].dropna().to_numpy(float)
            d, lo, hi = difference(a, b, rng)
            verdicts[col] = (lo <= 0 <= hi, (hi - lo) / 2, -AREA_HALF_WIDTH < lo and hi < AREA_HALF_WIDTH)
            lines.append(
                f"| {name} | {sb3[col].mean():.3f} | {bat[col].mean():.3f} | {d:+.3f} [{lo:+.3f}, {hi:+.3f}] | "
                f"{(hi - lo) / 2:.3f} | {'yes' if lo <= 0 <= hi else 'NO'} |"
            )
        final = "final_return_10pct" if recurrent else "final_return_exact"
        area_ok = verdicts["area"][0] and verdicts["area"][1] < AREA_HALF_WIDTH
        passed = area_ok and verdicts[final][0]
        verdict = "PASS" if passed else "FAIL"
        if min(len(sb3), len(bat)) < MIN_RUNS:
            verdict = f"no verdict yet: {min(len(sb3), len(bat))} runs of an engine, the rule needs {MIN_RUNS}"
        lines += [
            "",
            f"**{verdict}** (rule: the area's interval contains 0 and is narrower than "
            f"±{AREA_HALF_WIDTH}; the {'final-10%' if recurrent else 'final exact'} return's contains 0).  The area's "
            f"interval {'lies' if verdicts['area'][2] else 'does not lie'} inside ±{AREA_HALF_WIDTH}.",
        ]
        per_run = sb3["seconds"].mean() / max(bat["seconds"].mean(), 1e-9)
        lines += [
            "",
            f"CPU seconds per run: SB3 {sb3['seconds'].mean():.0f}, batched {bat['seconds'].mean():.1f} "
            f"({per_run:.1f}x; different times of day and load: indicative only)",
        ]
    else:
        lines.append("| (fewer than 2 runs of an engine: no comparison yet) | | | | | |")
    text = "\n".join(lines) + "\n"
    from cfb_sb3.experiments.io import atomic_write_text

    atomic_write_text(out / "summary.md", text)
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="WindyPickUpKey-v0")
    parser.add_argument("--task", type=int, default=0, help="target task index")
    parser.add_argument("--runs", type=int, default=30, help="runs per engine (seeds 0..runs-1)")
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--engines", nargs="+", choices=["batched", "sb3"], default=["batched", "sb3"])
    parser.add_argument("--out", type=Path, default=None, help="default: results/engine-equivalence/<env-id>")
    parser.add_argument("--report", action="store_true", help="only rewrite summary.md from the runs done")
    parser.add_argument(
        "--recurrent",
        action="store_true",
        help="RL²'s adaptation (RecurrentPPO at Table 3, from a random initialisation) instead of PPO; out folder "
        "default results/engine-equivalence/<env-id>-recurrent",
    )
    parser.add_argument(
        "--rl2-setting",
        choices=list(RL2_SETTINGS),
        default="table3",
        help="--recurrent: Table 3's 30 epochs x batch 32, or the -fig grids' 2 x 128 (out folder ...-recurrent-fig)",
    )
    args = parser.parse_args(argv)
    if args.runs < 2 or args.iterations < 1:
        parser.error(f"--runs must be >= 2 and --iterations >= 1, got {args.runs} and {args.iterations}")
    suffix = ("-recurrent" + ("" if args.rl2_setting == "table3" else f"-{args.rl2_setting}")) if args.recurrent else ""
    out = args.out or Path("results") / "engine-equivalence" / (args.env_id + suffix)
    if args.recurrent:
        runners: dict = {
            "batched": partial(run_recurrent_batched, setting=args.rl2_setting),
            "sb3": partial(run_recurrent_sb3, setting=args.rl2_setting),
        }
    else:
        runners = {"batched": run_batched, "sb3": run_sb3}
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if not args.report:
        print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
        done = load_rows(out)
        for engine in args.engines:
            have = set(done.loc[(done["engine"] == engine) & (done["iterations"] == args.iterations), "seed"].astype(int))
            todo = [s for s in range(args.runs) if s not in have]
            print(f"{engine}: {len(have)} runs done, {len(todo)} to run", flush=True)
            runners[engine](out, args.env_id, args.task, todo, args.iterations)
            report(out, args.env_id, args.task, args.recurrent, args.iterations, args.rl2_setting)
    sys.stdout.write(report(out, args.env_id, args.task, args.recurrent, args.iterations, args.rl2_setting))


if __name__ == "__main__":
    main()

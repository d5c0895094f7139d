"""Per-run speed of the batched DPT deployment against ``dpt_adapt``, measured in one run.

Both deploy the paper's DPT (``pick-up-key-paper``: context_len 128, d_model 64, 2 layers, 2 heads; 512-frame
iterations) on Pick-Up-Key's target tasks in this process with one torch thread, in pairs: for every repeat and K,
``dpt_adapt`` on one run, then ``dpt_adapt_batch`` on K runs (the grid's first K in the runner's order: 5 target
tasks x 3 seeds, the runs of seed ``s`` sharing the model of meta-seed ``s``).  A pair's ratio is ``dpt_adapt``'s
CPU seconds over the batch's CPU seconds per run (wall-clock beside it), next to the 1-minute load average; the
machine's other load hits both halves of a pair alike.  The models have random weights: the work per frame does not
depend on them.  The run timed both ways in a pair is checked to give the same rows (``wall_time`` aside).

    OMP_NUM_THREADS=1 python bench/dpt_speed.py                      # K = 1, 5, 15; 3 repeats of 2 iterations
    OMP_NUM_THREADS=1 python bench/dpt_speed.py --ks 15 --repeats 3 --iterations 3
"""

from __future__ import annotations

import argparse
import os
import time

import pandas as pd
import torch as th

from cfb_sb3.dpt import DPT, dpt_adapt
from cfb_sb3.dpt.batched_deployment import dpt_adapt_batch

ROW = ["iteration", "timesteps", "ep_rew_mean", "ep_len_mean", "success_rate", "n_episodes"]


def _timed(fn):
    load = os.getloadavg()[0]
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - cpu, time.perf_counter() - wall, (load + os.getloadavg()[0]) / 2


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 5, 15], help="batch sizes K (at most 15)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats")
    parser.add_argument("--iterations", type=int, default=2, help="512-frame iterations per measurement")
    parser.add_argument("--env-id", default="WindyPickUpKey-v0")
    args = parser.parse_args(argv)
    if max(args.ks) > 15 or min(args.ks) < 1:
        parser.error(f"--ks must lie in 1..15 (the grid's 15 runs), got {args.ks}")
    th.set_num_threads(1)
    threads = os.environ.get("OMP_NUM_THREADS")
    print(f"load average before: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} cores, OMP_NUM_THREADS={threads}")
    from cfb_sb3.windy.tasks import compile_task

    cmdp = compile_task(args.env_id, 0, domain="target", confounding="strong")
    obs_dim = cmdp.obs_table.shape[1]
    models = [DPT(obs_dim, cmdp.n_actions, context_len=128, d_model=64, n_layers=2, n_heads=2, seed=s) for s in range(3)]
    grid = [(t, s) for t in range(5) for s in range(3)]  # the runner's order: task-major
    kw = dict(n_iterations=args.iterations, n_steps=512)
    rows, summary, same = [], [], True
    dpt_adapt_batch([models[0]], args.env_id, [0], [0], n_iterations=1, n_steps=64)  # warm-up (imports, caches)
    for repeat in range(args.repeats):
        for k in args.ks:  # a pair: one dpt_adapt run, then the batch of K, so that both see the same load
            runs = grid[:k]
            t, s = grid[(repeat * len(args.ks) + args.ks.index(k)) % k]
            ref, base_cpu, base_wall, base_load = _timed(lambda t=t, s=s: dpt_adapt(models[s], args.env_id, t, seed=s, **kw))
            curves, cpu, wall, load = _timed(
                lambda runs=runs: dpt_adapt_batch(
                    [models[s] for _, s in runs], args.env_id, [t for t, _ in runs], [s for _, s in runs], **kw
                )
            )
            same &= curves[runs.index((t, s))][ROW].equals(ref[ROW])
            for engine, n, c, w, lo in (("dpt_adapt", 1, base_cpu, base_wall, base_load), ("batched", k, cpu, wall, load)):
                rows.append(dict(repeat=repeat, k=k, engine=engine, runs=n, cpu_s=c, wall_s=w, load_1min=lo))
            summary.append(
                dict(
                    k=k,
                    repeat=repeat,
                    cpu_ratio=base_cpu / (cpu / k),
                    wall_ratio=base_wall / (wall / k),
                    load_1min=(base_load + load) / 2,
                )
            )
    frame = pd.DataFrame(rows)
    frame["cpu_per_run_iteration_s"] = frame["cpu_s"] / frame["runs"] / args.iterations
    frame["wall_per_run_iteration_s"] = frame["wall_s"] / frame["runs"] / args.iterations
    print("\nper measurement:")
    print(frame.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    ratios = pd.DataFrame(summary)
    print("\nratio = dpt_adapt seconds per iteration over the batch's seconds per iteration and run (same repeat):")
    print(ratios.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print("\nmedian per K:")
    print(ratios.groupby("k")[["cpu_ratio", "wall_ratio", "load_1min"]].median().to_string(float_format=lambda v: f"{v:.3g}"))
    print(f"\nthe runs timed both ways give the same rows: {same}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

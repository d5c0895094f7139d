"""Per-learner speed of the batched PPO engine against SB3's ``adapt()``, measured in one run.

Both engines run PPO adaptation (Table 2, 512 frames per iteration) interleaved in this process with one torch
thread (:func:`cfb_sb3.batched.benchmark.engine_speed`); the ratio is SB3's seconds per iteration over the
batch's seconds per iteration and learner, next to the 1-minute load average during each pair.  The machine's
other load hits both engines alike, so ratios are more trustworthy than the absolute times.

    OMP_NUM_THREADS=1 python bench/engine_speed.py                 # K = 1, 5, 15, 45; 3 repeats
    OMP_NUM_THREADS=1 python bench/engine_speed.py --ks 1 15 --repeats 2 --grad-backends
    OMP_NUM_THREADS=1 python bench/engine_speed.py --recurrent --iterations 2 --repeats 1   # RL², Table 3
"""

from __future__ import annotations

import argparse
import os

from cfb_sb3.batched.benchmark import engine_speed, grad_backends, recurrent_engine_speed, summarise


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 5, 15, 45], help="batch sizes K")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats")
    parser.add_argument("--iterations", type=int, default=4, help="PPO iterations per measurement (>= 2)")
    parser.add_argument("--env-id", default="WindyPickUpKey-v0")
    parser.add_argument("--grad-backends", action="store_true", help="also time torch.func vmap against batched matmuls")
    parser.add_argument(
        "--recurrent",
        action="store_true",
        help="RL²'s RecurrentPPO adaptation at Table 3 (30 epochs x batch 32, LSTM 64) instead of PPO: sb3-contrib "
        "against adapt_rl2_batch (an sb3-contrib iteration takes seconds: use --iterations 2 --repeats 1)",
    )
    args = parser.parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} cores")
    speed = recurrent_engine_speed if args.recurrent else engine_speed
    frame = speed(args.ks, env_id=args.env_id, n_iterations=args.iterations, repeats=args.repeats)
    print("\nper measurement:")
    print(frame.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print("\nper K (ratio = SB3 s/iteration over batched s/iteration/learner):")
    print(summarise(frame).to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    if args.grad_backends:
        print("\none PPO gradient step of K learners (ms):")
        for k in args.ks:
            print(grad_backends(k))
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

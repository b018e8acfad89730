"""MADDPG training options: speed of ``actor_gradient`` and ``critic_dtype``, and their effect on learning.

In one run:
1. Training throughput (env-steps/s during ``learn``, one torch thread): 3v3, 8 copies, graph critics,
   both teams learning, batch 128, one gradient step per VecEnv step, for ``actor_gradient`` in
   ``per_drone`` / ``joint`` and ``critic_dtype`` in ``float32`` / ``bfloat16``. The configurations are
   timed in turn, ``--repeats`` rounds, and the best round of each is reported (the machine is shared).
2. The 1v1 learning check of ``tests/maddpg/test_learning.py`` (blue against the scripted red, 16 copies,
   80,000 timesteps, seed 1, win rate over 200 evaluation games before and after) with the defaults, with
   ``critic_dtype="bfloat16"`` and with ``actor_gradient="joint"``.

An env-step is one step of one game copy.

    python benchmarks/maddpg_options.py [--steps 100] [--repeats 2] [--timesteps 80000] [--seed 1]
        [--skip-learning] [--skip-throughput] [--learn default bf16 joint] [--markdown out.md] [--quick]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
from _machine import cpu_model  # noqa: E402

from sb3_marl_gnn import MADDPG, evaluate_teams, make_defence_vec_env  # noqa: E402

N_ENVS, N_BLUE, N_RED, BATCH = 8, 3, 3, 128
OPTIONS = [("per_drone", "float32"), ("joint", "float32"), ("per_drone", "bfloat16"), ("joint", "bfloat16")]
LEARN = {"default": ("defaults (per_drone, float32)", {}),
         "bf16": ("critic_dtype=bfloat16", {"critic_dtype": "bfloat16"}),
         "joint": ("actor_gradient=joint", {"actor_gradient": "joint"})}


def throughput(actor_gradient: str, critic_dtype: str, vec_steps: int) -> float:
    """Env-steps per second of ``learn`` once training has started."""
    env = make_defence_vec_env(n_envs=N_ENVS, n_blue=N_BLUE, n_red=N_RED, seed=0)
    warmup = 2 * BATCH * env.num_envs // N_ENVS
    model = MADDPG("GnnCriticPolicy", env, batch_size=BATCH, learning_starts=warmup, seed=0,
                   actor_gradient=actor_gradient, critic_dtype=critic_dtype)
    model.learn(warmup + 5 * env.num_envs)  # past warm-up, a few gradient steps done
    start = model.num_timesteps
    t0 = time.perf_counter()
    model.learn(vec_steps * env.num_envs, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    return (model.num_timesteps - start) / (N_BLUE + N_RED) / seconds


def learning(timesteps: int, seed: int, n_eval: int, **options) -> tuple[float, float, float]:
    """Blue's win rate against the scripted red before and after ``learn(timesteps)``, and the seconds."""
    env = make_defence_vec_env(n_envs=16, n_blue=1, n_red=1, seed=seed)
    model = MADDPG("GnnCriticPolicy", env, learning_teams=("blue",), opponent="heuristic", seed=seed, **options)
    eval_env = make_defence_vec_env(n_envs=min(50, n_eval), n_blue=1, n_red=1, seed=1000 + seed)
    before = evaluate_teams(model, eval_env, n_episodes=n_eval)["blue"]["win_rate"]
    t0 = time.perf_counter()
    model.learn(timesteps)
    seconds = time.perf_counter() - t0
    after = evaluate_teams(model, eval_env, n_episodes=n_eval)["blue"]["win_rate"]
    return before, after, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="VecEnv steps timed per configuration and round")
    parser.add_argument("--repeats", type=int, default=2, help="rounds over the configurations (best kept)")
    parser.add_argument("--timesteps", type=int, default=80_000, help="learning-check budget (drone steps)")
    parser.add_argument("--seed", type=int, default=1, help="learning-check seed (the slow test's: 1)")
    parser.add_argument("--n-eval", type=int, default=200, help="evaluation games of the learning check")
    parser.add_argument("--skip-learning", action="store_true", help="throughput only")
    parser.add_argument("--skip-throughput", action="store_true", help="learning check only")
    parser.add_argument("--learn", nargs="+", choices=sorted(LEARN), default=list(LEARN),
                        help="which learning-check runs (all three by default)")
    parser.add_argument("--markdown", default=None, help="also write the tables to this file")
    parser.add_argument("--quick", action="store_true", help="tiny run (seconds), for the benchmark tests")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.repeats, args.timesteps, args.n_eval = 2, 1, 1_100, 2
    torch.set_num_threads(1)

    lines: list[str] = []
    best = {opt: 0.0 for opt in OPTIONS}
    for _ in range(0 if args.skip_throughput else args.repeats):
        for opt in OPTIONS:
            best[opt] = max(best[opt], throughput(*opt, args.steps))
            print(f"{opt}: {best[opt]:.1f} env-steps/s (best so far)", flush=True)
    base = best[("per_drone", "float32")]
    lines += [] if args.skip_throughput else [
        f"Machine: {cpu_model()}, {os.cpu_count()} cores (shared), 1 torch thread, torch {torch.__version__}, "
        f"Python {platform.python_version()}. 3v3, {N_ENVS} copies, graph critics, both teams learning, batch "
        f"{BATCH}, one gradient step per VecEnv step, {args.steps} VecEnv steps timed, best of {args.repeats}.",
        "",
        "| option (actor_gradient, critic_dtype) | env-steps/s | vs per_drone, float32 |",
        "|---|---|---|",
    ]
    lines += [] if args.skip_throughput else [f"| {ag}, {dt} | {v:.1f} | {v / base:.2f}x |"
                                              for (ag, dt), v in best.items()]

    if not args.skip_learning:
        lines += ["", f"1v1 learning check: blue vs the scripted red, 16 copies, {args.timesteps:,} timesteps, "
                      f"seed {args.seed}, win rate over {args.n_eval} evaluation games.", "",
                  "| option | untrained win rate | trained win rate | gain | learn seconds |", "|---|---|---|---|---|"]
        for name, options in (LEARN[key] for key in args.learn):
            before, after, seconds = learning(args.timesteps, args.seed, args.n_eval, **options)
            print(f"{name}: {before:.3f} -> {after:.3f} in {seconds:.0f} s", flush=True)
            lines.append(f"| {name} | {before:.3f} | {after:.3f} | {after - before:+.3f} | {seconds:.0f} |")
    table = "\n".join(lines)
    print(table)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(table + "\n")


if __name__ == "__main__":
    main()

"""Training throughput: env-steps/s during ``learn``, one thread, 3v3, 8 copies.

Compares, in one run and on the same vectorised env:
- MADDPG with ``GnnCriticPolicy`` (graph critics, both teams learning);
- MADDPG with ``MlpCriticPolicy`` (feed-forward critics);
- SB3's TD3 with an ``MlpPolicy`` whose actor has the same size (3 x 128), every drone an independent row
  (the parameter-sharing baseline),
with the same batch size (128), train frequency (every VecEnv step) and gradient steps (1).
An env-step is one step of one game copy (8 per VecEnv step).

It also counts the floating-point operations of one training call of each algorithm
(``torch.utils.flop_counter``) and times a ``(1152 x 128) @ (128 x 128)`` matmul, the graph critic's
typical product, in the same run: ``GFLOP / matmul rate`` is the least time a gradient step can take on
this machine, so ``copies / that time`` bounds the env-steps/s any implementation of the same networks
could reach here.

    python benchmarks/train_throughput.py [--steps 300] [--markdown out.md]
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
from stable_baselines3 import TD3  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from sb3_marl_gnn import MADDPG, make_defence_vec_env  # noqa: E402

N_ENVS, N_BLUE, N_RED = 8, 3, 3
BATCH, TRAIN_FREQ, GRAD_STEPS = 128, 1, 1


def build(kind: str):
    env = make_defence_vec_env(n_envs=N_ENVS, n_blue=N_BLUE, n_red=N_RED, seed=0)
    warmup = 2 * BATCH * env.num_envs // N_ENVS  # enough rows for the first batches of either algorithm
    if kind == "td3":
        model = TD3("MlpPolicy", env, batch_size=BATCH, train_freq=TRAIN_FREQ, gradient_steps=GRAD_STEPS,
                    learning_starts=warmup, policy_kwargs={"net_arch": [128, 128, 128]}, seed=0)
    else:
        policy = "GnnCriticPolicy" if kind == "maddpg_gnn" else "MlpCriticPolicy"
        model = MADDPG(policy, env, batch_size=BATCH, train_freq=TRAIN_FREQ, gradient_steps=GRAD_STEPS,
                       learning_starts=warmup, seed=0)
    return model, env, warmup


def measure(kind: str, vec_steps: int) -> tuple[float, float]:
    """Env-steps per second of ``learn`` once training has started, and GFLOP per gradient step."""
    model, env, warmup = build(kind)
    model.learn(warmup + 10 * env.num_envs)  # past warm-up, a few gradient steps done
    start_steps = model.num_timesteps
    t0 = time.perf_counter()
    model.learn(vec_steps * env.num_envs, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    rows = model.num_timesteps - start_steps
    # TD3 updates its actor every second step (policy_delay 2): count two steps and halve.
    steps = 2 if kind == "td3" else 1
    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=steps, batch_size=BATCH)
    return rows / (N_BLUE + N_RED) / seconds, counter.get_total_flops() / steps / 1e9


def matmul_gflops(repeats: int = 300) -> float:
    """Sustained single-thread fp32 GFLOP/s of the graph critic's typical matmul on this machine."""
    a, b = torch.randn(1152, 128), torch.randn(128, 128)
    for _ in range(20):
        a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * 1152 * 128 * 128 * repeats / (time.perf_counter() - t0) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="VecEnv steps timed per configuration")
    parser.add_argument("--markdown", default=None, help="also write the table to this file")
    parser.add_argument("--quick", action="store_true", help="tiny run (seconds): 2 VecEnv steps timed")
    args = parser.parse_args()
    if args.quick:
        args.steps = 2
    torch.set_num_threads(1)
    results, gflop = {}, {}
    for kind in ("td3", "maddpg_gnn", "maddpg_mlp"):
        results[kind], gflop[kind] = measure(kind, args.steps)
        print(f"{kind}: {results[kind]:.0f} env-steps/s, {gflop[kind]:.3f} GFLOP per gradient step", flush=True)
    rate = matmul_gflops()
    td3 = results["td3"]
    lines = [
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, 1 torch thread, torch {torch.__version__}, "
        f"Python {platform.python_version()}. 3v3, {N_ENVS} copies ({N_ENVS * (N_BLUE + N_RED)} rows), batch "
        f"{BATCH}, train_freq {TRAIN_FREQ}, gradient_steps {GRAD_STEPS}, {args.steps} VecEnv steps timed. "
        f"Matmul rate (1152x128 @ 128x128, fp32): {rate:.0f} GFLOP/s.",
        "",
        "| algorithm | env-steps/s | vs TD3 | GFLOP per gradient step | compute-bound ceiling, env-steps/s |",
        "|---|---|---|---|---|",
    ]
    names = {"td3": "SB3 TD3, MlpPolicy 3x128 (shared by all drones)", "maddpg_gnn": "MADDPG, GnnCriticPolicy",
             "maddpg_mlp": "MADDPG, MlpCriticPolicy"}
    for kind, value in results.items():
        ceiling = N_ENVS / (gflop[kind] / rate)  # copies per VecEnv step / least seconds per gradient step
        lines.append(f"| {names[kind]} | {value:.0f} | {value / td3:.2f}x | {gflop[kind]:.3f} | {ceiling:.0f} |")
    ratio = results["maddpg_gnn"] / td3
    verdict = "PASS" if ratio >= 0.5 else "FALLS SHORT"
    lines += ["", f"Target: MADDPG with the graph critic >= 0.5x TD3's throughput: {ratio:.2f}x -> {verdict}"]
    table = "\n".join(lines)
    print(table)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(table + "\n")


if __name__ == "__main__":
    main()

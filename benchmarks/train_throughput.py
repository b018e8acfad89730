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

    python benchmarks/train_throughput.py [--steps 300] [--markdown out.md] [--device cpu|cuda]
    python benchmarks/train_throughput.py --profile     # per-op profile of graph-critic gradient steps
    python benchmarks/train_throughput.py --quick       # tiny smoke run (batch 16, 3 steps)
    python benchmarks/train_throughput.py --algo mappo  # MAPPO (graph and MLP value) beside SB3 PPO, 3v3

``--algo mappo`` runs ``_ppo_throughput.py``'s comparison (64 copies, 4 rollouts of 64 steps; 16 copies and 2
rollouts with ``--quick``): MAPPO with the graph and the MLP value beside SB3's PPO on the same env, every
drone an independent row, the same actor.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
from _machine import cpu_model, matmul_gflops  # noqa: E402
from stable_baselines3 import TD3  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from sb3_marl_gnn import MADDPG, make_defence_vec_env  # noqa: E402

N_ENVS, N_BLUE, N_RED = 8, 3, 3
BATCH, TRAIN_FREQ, GRAD_STEPS = 128, 1, 1


def build(kind: str, device: str = "cpu", batch: int = BATCH):
    env = make_defence_vec_env(n_envs=N_ENVS, n_blue=N_BLUE, n_red=N_RED, seed=0)
    warmup = 2 * batch * env.num_envs // N_ENVS  # enough rows for the first batches of either algorithm
    if kind == "td3":
        model = TD3("MlpPolicy", env, batch_size=batch, train_freq=TRAIN_FREQ, gradient_steps=GRAD_STEPS,
                    learning_starts=warmup, policy_kwargs={"net_arch": [128, 128, 128]}, seed=0, device=device)
    else:
        policy = "GnnCriticPolicy" if kind == "maddpg_gnn" else "MlpCriticPolicy"
        model = MADDPG(policy, env, batch_size=batch, train_freq=TRAIN_FREQ, gradient_steps=GRAD_STEPS,
                       learning_starts=warmup, seed=0, device=device)
    return model, env, warmup


def profile_step(steps: int = 5, rows: int = 25, device: str = "cpu", batch: int = BATCH) -> str:
    """Per-op table (``torch.profiler``, self CPU time) of graph-critic MADDPG gradient steps.

    One ``train(gradient_steps=1)`` call is one gradient step of each of the two learning teams.
    Returns a markdown table: op, input shapes, ms per step, % of the profiled time, calls per step.
    """
    from torch.profiler import ProfilerActivity, profile

    model, env, warmup = build("maddpg_gnn", device, batch)
    model.learn(warmup + 10 * env.num_envs)
    for _ in range(3):
        model.train(gradient_steps=1, batch_size=batch)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for _ in range(steps):
            model.train(gradient_steps=1, batch_size=batch)
    events = [e for e in prof.key_averages(group_by_input_shape=True) if e.key.startswith("aten::")]
    total = sum(e.self_cpu_time_total for e in events)
    lines = [f"aten ops, self CPU time, {total / steps / 1e3:.1f} ms per gradient step (both teams) in all:",
             "", "| op | input shapes | ms per step | % | calls per step |", "|---|---|---:|---:|---:|"]
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:rows]:
        shapes = ", ".join(str(tuple(s)) for s in e.input_shapes if s)
        lines.append(f"| `{e.key}` | {shapes} | {e.self_cpu_time_total / steps / 1e3:.2f} | "
                     f"{100 * e.self_cpu_time_total / total:.1f} | {e.count / steps:.0f} |")
    return "\n".join(lines)


def measure(kind: str, vec_steps: int, device: str = "cpu", batch: int = BATCH) -> tuple[float, float]:
    """Env-steps per second of ``learn`` once training has started, and GFLOP per gradient step."""
    model, env, warmup = build(kind, device, batch)
    model.learn(warmup + 10 * env.num_envs)  # past warm-up, a few gradient steps done
    start_steps = model.num_timesteps
    t0 = time.perf_counter()
    model.learn(vec_steps * env.num_envs, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    rows = model.num_timesteps - start_steps
    # TD3 updates its actor every second step (policy_delay 2): count two steps and halve.
    steps = 2 if kind == "td3" else 1
    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=steps, batch_size=batch)
    return rows / (N_BLUE + N_RED) / seconds, counter.get_total_flops() / steps / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=("maddpg", "mappo"), default="maddpg",
                        help="maddpg: MADDPG (graph, MLP) beside SB3 TD3; mappo: MAPPO (graph, MLP) beside SB3 PPO")
    parser.add_argument("--steps", type=int, default=300, help="VecEnv steps timed per configuration")
    parser.add_argument("--markdown", default=None, help="also write the table to this file")
    parser.add_argument("--device", default="cpu", help="torch device for every model, e.g. cpu or cuda")
    parser.add_argument("--quick", action="store_true", help="a few steps at batch 16 (a smoke test, seconds)")
    parser.add_argument("--profile", action="store_true",
                        help="print the per-op profile of graph-critic MADDPG gradient steps and stop")
    parser.add_argument("--keep-freed-memory", action="store_true",
                        help="call sb3_marl_gnn.nn.keep_freed_memory() first (glibc keeps freed blocks)")
    args = parser.parse_args()
    if args.algo == "mappo":
        if args.device != "cpu" or args.profile:
            parser.error("--algo mappo measures on the CPU without --profile")
        from _ppo_throughput import report

        table = report(*((16, 2) if args.quick else (64, 4)))
        print(table)
        if args.markdown:
            with open(args.markdown, "w") as f:
                f.write(table + "\n")
        return
    if args.quick:
        args.steps = 2
    torch.set_num_threads(1)
    if args.keep_freed_memory:
        from sb3_marl_gnn.nn import keep_freed_memory

        print(f"keep_freed_memory(): {keep_freed_memory()}")
    batch = 16 if args.quick else BATCH
    if args.quick:
        args.steps = 3
    if args.profile:
        print(profile_step(steps=1 if args.quick else 5, device=args.device, batch=batch))
        return
    results, gflop = {}, {}
    for kind in ("td3", "maddpg_gnn", "maddpg_mlp"):
        results[kind], gflop[kind] = measure(kind, args.steps, args.device, batch)
        print(f"{kind}: {results[kind]:.0f} env-steps/s, {gflop[kind]:.3f} GFLOP per gradient step", flush=True)
    rate = matmul_gflops(1152, 128, 128, 30 if args.quick else 300, args.device)  # the graph critic's typical product
    td3 = results["td3"]
    lines = [
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, 1 torch thread, torch {torch.__version__}, "
        f"Python {platform.python_version()}, device {args.device}. 3v3, {N_ENVS} copies "
        f"({N_ENVS * (N_BLUE + N_RED)} rows), batch {batch}, train_freq {TRAIN_FREQ}, "
        f"gradient_steps {GRAD_STEPS}, {args.steps} VecEnv steps timed. "
        f"Matmul rate (1152x128 @ 128x128, fp32): {rate:.0f} GFLOP/s.",
        "",
        "| algorithm | env-steps/s | vs TD3 | vs MADDPG-MLP | GFLOP per gradient step "
        "| compute-bound ceiling, env-steps/s | % of ceiling |",
        "|---|---|---|---|---|---|---|",
    ]
    names = {"td3": "SB3 TD3, MlpPolicy 3x128 (shared by all drones)", "maddpg_gnn": "MADDPG, GnnCriticPolicy",
             "maddpg_mlp": "MADDPG, MlpCriticPolicy"}
    ceilings = {kind: N_ENVS / (gflop[kind] / rate) for kind in results}  # copies / least s per step
    mlp = results["maddpg_mlp"]
    for kind, value in results.items():
        lines.append(f"| {names[kind]} | {value:.0f} | {value / td3:.2f}x | {value / mlp:.2f}x | {gflop[kind]:.3f} "
                     f"| {ceilings[kind]:.0f} | {100 * value / ceilings[kind]:.0f} % |")
    gnn = results["maddpg_gnn"]
    share, ratio = gnn / ceilings["maddpg_gnn"], gnn / mlp
    lines += [
        "",
        f"Target: graph-critic MADDPG >= 50 % of its compute-bound ceiling: {100 * share:.0f} % -> "
        f"{'PASS' if share >= 0.5 else 'FALLS SHORT'}",
        f"Target: graph-critic MADDPG >= 0.5x MADDPG-MLP in the same run: {ratio:.2f}x -> "
        f"{'PASS' if ratio >= 0.5 else 'FALLS SHORT'}",
    ]
    table = "\n".join(lines)
    print(table)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(table + "\n")


if __name__ == "__main__":
    main()

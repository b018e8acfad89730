"""PPO training throughput: env-steps/s during ``learn``, one thread, 3v3.

Compares, in one run and on the same vectorised env (both teams learning):
- MAPPO with ``GnnCriticPolicy`` (a GATv2 + GMT value per team);
- MAPPO with ``MlpCriticPolicy`` (an MLP value on the concatenated team observation);
- SB3's ``PPO`` with an ``MlpPolicy`` whose actor has the same size (3 x 128) and a 3 x 128 value, every
  drone an independent row (the independent-learner baseline, one network for all drones),
with the same rollout (``n_steps`` per copy), 5 epochs and 4 minibatches per rollout. An env-step is one
step of one game copy. The number of the whole ``learn`` (collection and training) is reported, and the
share of it spent in ``train``.

Beside each rate: the matmul work of one rollout (``torch.utils.flop_counter``, collection and training,
per env-step), the single-thread fp32 matmul rate of the graph value's typical product on this machine,
the compute-bound ceiling ``rate / work`` (env-steps/s if every FLOP ran at that rate and nothing else
took time) and the share of it reached. The ceiling of SB3 PPO over that of MAPPO-GNN is the speed ratio
the two could have at equal efficiency: the work ratio, not the code, then decides the target.

    python benchmarks/train_throughput.py --algo mappo [--quick] [--markdown out.md]

A module of ``train_throughput.py`` (the leading underscore keeps it out of the list of scripts), not a
script of its own.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import platform  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
from _machine import cpu_model, matmul_gflops  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from sb3_marl_gnn import make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.mappo import MAPPO  # noqa: E402

N_BLUE, N_RED, N_STEPS, N_EPOCHS, N_MINIBATCHES = 3, 3, 64, 5, 4
KINDS = {"mappo_gnn": "MAPPO, graph value", "mappo_mlp": "MAPPO, MLP value", "ppo": "SB3 PPO, rows"}


def build(kind: str, copies: int):
    env = make_defence_vec_env(n_envs=copies, n_blue=N_BLUE, n_red=N_RED, seed=0)
    if kind == "ppo":
        batch = N_STEPS * env.num_envs // N_MINIBATCHES
        model = PPO("MlpPolicy", env, n_steps=N_STEPS, batch_size=batch, n_epochs=N_EPOCHS, seed=0,
                    policy_kwargs={"net_arch": {"pi": [128, 128, 128], "vf": [128, 128, 128]}}, device="cpu")
    else:
        policy = "GnnCriticPolicy" if kind == "mappo_gnn" else "MlpCriticPolicy"
        model = MAPPO(policy, env, n_steps=N_STEPS, batch_size=N_STEPS * copies // N_MINIBATCHES,
                      n_epochs=N_EPOCHS, seed=0, device="cpu")
    return model, env


def measure(kind: str, copies: int, rollouts: int) -> tuple[float, float, float]:
    """Env-steps per second of ``learn`` over ``rollouts`` rollouts (after one warm-up rollout), the
    fraction of that time spent in ``train``, and the matmul GFLOP per env-step of one more rollout."""
    model, env = build(kind, copies)
    model.learn(N_STEPS * env.num_envs)  # warm-up: first allocations, one training round
    train_time = [0.0]
    original_train = model.train

    def timed_train() -> None:
        t = time.perf_counter()
        original_train()
        train_time[0] += time.perf_counter() - t

    model.train = timed_train
    t0 = time.perf_counter()
    model.learn(rollouts * N_STEPS * env.num_envs, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    share = train_time[0] / seconds
    with FlopCounterMode(display=False) as counter:  # after the timing: the counter slows every op
        model.learn(N_STEPS * env.num_envs, reset_num_timesteps=False)
    return (rollouts * N_STEPS * copies / seconds, share,
            counter.get_total_flops() / (N_STEPS * copies) / 1e9)


def report(copies: int, rollouts: int) -> str:
    """Measure the three set-ups (one thread) and return the markdown table with the target line."""
    torch.set_num_threads(1)
    results = {kind: measure(kind, copies, rollouts) for kind in KINDS}
    # the graph value's typical product in train: a minibatch of 1,024 three-node graphs, 128 x 128 layer
    rate = matmul_gflops(3072, 128, 128, repeats=200)
    base = results["ppo"][0]
    ceilings = {kind: rate / gflop for kind, (_, _, gflop) in results.items()}
    lines = [
        f"{N_BLUE}v{N_RED}, {copies} copies, n_steps {N_STEPS}, {N_EPOCHS} epochs x {N_MINIBATCHES} minibatches, "
        f"{rollouts} rollouts, 1 thread, torch {torch.__version__}, {cpu_model()} ({platform.machine()})",
        "",
        f"Matmul rate ((3072, 128) @ (128, 128), fp32): {rate:.0f} GFLOP/s.",
        "",
        "| algorithm | env-steps/s | x SB3 PPO | share of time in train | MFLOP per env-step "
        "| compute-bound ceiling, env-steps/s | % of ceiling |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind, (speed, share, gflop) in results.items():
        lines.append(f"| {KINDS[kind]} | {speed:,.0f} | {speed / base:.2f} | {share:.0%} | {1e3 * gflop:.1f} "
                     f"| {ceilings[kind]:,.0f} | {100 * speed / ceilings[kind]:.0f} % |")
    ratio = results["mappo_gnn"][0] / base
    at_equal_efficiency = ceilings["mappo_gnn"] / ceilings["ppo"]
    needed = 0.5 * base / ceilings["mappo_gnn"]
    lines += ["", f"Target: MAPPO-GNN >= 0.5x SB3 PPO in the same run: {ratio:.2f}x -> "
              f"{'PASS' if ratio >= 0.5 else 'FALLS SHORT'}",
              f"At equal efficiency (same share of the ceiling) MAPPO-GNN would run at {at_equal_efficiency:.2f}x "
              f"SB3 PPO (the work ratio); 0.5x needs {100 * needed:.0f} % of its ceiling, SB3 PPO reaches "
              f"{100 * base / ceilings['ppo']:.0f} % of its own."]
    return "\n".join(lines)

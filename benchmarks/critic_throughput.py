"""Single-thread throughput of the team critics: dense graph layers vs PyG graph layers vs MLP baseline.

Times ``QCritic`` (default study sizes) with ``impl="dense"`` and ``impl="pyg"`` (same weights) and the
feed-forward ``MlpQCritic``, for batches of team graphs of ``n`` drones, with the game's observation
size ``1 + 6 + 6 (n - 1) + 6 n``. "forward" runs under ``torch.no_grad()`` (as target-value
computation does); "forward+backward" is one forward plus ``backward()`` of the summed output, with
the gradients zeroed in between (as a training step does, less the optimiser).

The three models are timed in turn inside each repetition, so a slow patch of a shared machine hits
them alike; the table reports the median over repetitions. Big cases get fewer repetitions
(``--repeats`` up to 1024 * 9 graph-pairs per batch, 3 up to 65536, then 2), so the full run stays
around a minute.

A second table times forward+backward of ``QCritic`` (dense) against ``MlpQCritic`` at the shapes
MADDPG trains with (``--train-batches``, default 128 and 3 * 128 = 384, for the critic loss and the
actor loss over the three drones), ``--train-nodes`` (3) drones. A third times the actor loss's n
per-drone variants built by hand against ``QCritic.q_per_drone`` (checked equal to 1e-5 first).
Every (n, batch) case first checks that the dense and PyG critics agree to 1e-5.

Usage::

    python benchmarks/critic_throughput.py                     # both tables (about a minute)
    python benchmarks/critic_throughput.py --batches 256 --nodes 3 --repeats 3 --train-batches
    python benchmarks/critic_throughput.py --quick                # tiny sizes, seconds (smoke test)
    python benchmarks/critic_throughput.py --device cuda          # on a GPU (times synchronised)
"""

from __future__ import annotations

import os
import sys

# One thread, set before torch is imported so that OpenMP/MKL pick it up too.
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import torch  # noqa: E402
import torch_geometric  # noqa: E402

# Run from a checkout without installing: put the repository root on the path.
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from _machine import cpu_model  # noqa: E402

from sb3_marl_gnn.nn import MlpQCritic, QCritic, compile_critic  # noqa: E402

CPU = torch.device("cpu")


def game_obs_dim(n: int) -> int:
    """Per-drone observation size of the defence game for n-v-n."""
    return 1 + 6 + 6 * (n - 1) + 6 * n


def _timed(fn: Callable[[], None], device: torch.device = CPU) -> float:
    start = time.perf_counter()
    fn()
    _sync(device)
    return (time.perf_counter() - start) * 1e3


def repeats_for(n: int, batch: int, repeats: int) -> int:
    """Fewer timed repetitions for the big cases (the pairwise work grows with batch * n^2)."""
    work = batch * n * n
    if work <= 1024 * 9:
        return repeats
    return min(repeats, 3) if work <= 65536 else min(repeats, 2)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_case(
    n: int,
    batch: int,
    repeats: int,
    warmup: int,
    names: tuple[str, ...] = ("dense", "pyg", "mlp"),
    device: torch.device = CPU,
) -> dict[str, tuple[float, float]]:
    """Median (forward ms, forward+backward ms) per model for one (n, batch).

    Raises:
        RuntimeError: the dense and PyG outputs differ by more than 1e-5 (the same weights are loaded
            into both, so a difference is a bug, not noise).
    """
    obs_dim = game_obs_dim(n)
    torch.manual_seed(0)
    builders: dict[str, Callable[[], torch.nn.Module]] = {
        "dense": lambda: QCritic(obs_dim, 3, n, impl="dense"),
        "pyg": lambda: QCritic(obs_dim, 3, n, impl="pyg"),
        "mlp": lambda: MlpQCritic(obs_dim, 3, n),
    }
    builders["compiled"] = builders["dense"]
    models = {name: builders[name]().to(device) for name in names}
    obs = torch.randn(batch, n, obs_dim, device=device)
    actions = torch.rand(batch, n, 3, device=device) * 2 - 1
    if "compiled" in models:
        models["compiled"].load_state_dict(models["dense"].state_dict())

        def example(model: torch.nn.Module) -> None:  # both modes are timed, so compile both now
            with torch.no_grad():
                model(obs, actions)
            model(obs, actions).sum().backward()

        seconds = compile_critic(models["compiled"], example)
        print(f"(n = {n}, batch {batch}: compile + first calls {seconds} s)" if seconds is not None
              else "(compile failed: the 'compiled' row is eager)", flush=True)
        with torch.no_grad():
            diff = (models["dense"](obs, actions) - models["compiled"](obs, actions)).abs().max().item()
        if diff > 1e-5:
            raise RuntimeError(f"compiled and eager critics differ by {diff:.2e} (> 1e-5)")
    if "pyg" in models and "dense" in models:
        models["pyg"].load_state_dict(models["dense"].state_dict())
        with torch.no_grad():
            diff = (models["dense"](obs, actions) - models["pyg"](obs, actions)).abs().max().item()
        if diff > 1e-5:
            raise RuntimeError(f"dense and PyG critics differ by {diff:.2e} (> 1e-5) at n={n}, batch={batch}")

    def forward(model: torch.nn.Module) -> Callable[[], None]:
        def run() -> None:
            with torch.no_grad():
                model(obs, actions)

        return run

    def forward_backward(model: torch.nn.Module) -> Callable[[], None]:
        def run() -> None:
            model.zero_grad(set_to_none=True)
            model(obs, actions).sum().backward()

        return run

    times: dict[str, tuple[list[float], list[float]]] = {name: ([], []) for name in models}
    for rep in range(warmup + repeats):
        for name, model in models.items():
            t_fwd = _timed(forward(model), device)
            t_fb = _timed(forward_backward(model), device)
            if rep >= warmup:
                times[name][0].append(t_fwd)
                times[name][1].append(t_fb)
    return {name: (statistics.median(f), statistics.median(fb)) for name, (f, fb) in times.items()}


def bench_actor_loss(n: int, batch: int, repeats: int, device: torch.device) -> dict[str, float]:
    """Median forward+backward ms of the per-drone actor-loss pass, two ways, same weights.

    ``"expand"``: the n variants built by hand and sent through ``forward`` as one ``(n, B)`` batch
    (what MADDPG did); ``"q_per_drone"``: :meth:`QCritic.q_per_drone`. Both treat the critic's
    weights as constants (gradients to the actions only), as an actor loss does.

    Raises:
        RuntimeError: the two give Q values or action gradients more than 1e-5 apart.
    """
    obs_dim = game_obs_dim(n)
    torch.manual_seed(0)
    critic = QCritic(obs_dim, 3, n).to(device)
    obs = torch.randn(batch, n, obs_dim, device=device)
    actions = torch.rand(batch, n, 3, device=device) * 2 - 1
    own = (torch.rand(batch, n, 3, device=device) * 2 - 1).requires_grad_(True)
    eye = torch.eye(n, dtype=torch.bool, device=device)[:, None, :, None]

    def expand() -> torch.Tensor:
        joint = torch.where(eye, own.unsqueeze(0), actions.unsqueeze(0))
        for p in critic.parameters():
            p.requires_grad_(False)
        q = critic(obs.unsqueeze(0).expand(n, *obs.shape), joint)
        for p in critic.parameters():
            p.requires_grad_(True)
        return q

    def per_drone() -> torch.Tensor:
        return critic.q_per_drone(obs, actions, own)

    q_a, q_b = expand(), per_drone()
    (g_a,) = torch.autograd.grad(q_a.sum(), own)
    (g_b,) = torch.autograd.grad(q_b.sum(), own)
    diff = max((q_a - q_b).abs().max().item(), (g_a - g_b).abs().max().item())
    if diff > 1e-5:
        raise RuntimeError(f"q_per_drone differs from the expand path by {diff:.2e} (> 1e-5)")
    times: dict[str, list[float]] = {"expand": [], "q_per_drone": []}
    for rep in range(repeats + 2):
        for name, fn in (("expand", expand), ("q_per_drone", per_drone)):
            t = _timed(lambda fn=fn: fn().sum().backward(), device)
            if rep >= 2:
                times[name].append(t)
    return {name: statistics.median(values) for name, values in times.items()}


def machine_description() -> str:
    """CPU model, core count and library versions, for the results table."""
    model = cpu_model()
    return (
        f"{model}, {os.cpu_count()} logical cores (1 thread used: torch.get_num_threads() = "
        f"{torch.get_num_threads()}), torch {torch.__version__}, torch_geometric {torch_geometric.__version__}, "
        f"Python {platform.python_version()}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096])
    parser.add_argument("--nodes", type=int, nargs="+", default=[2, 3, 8])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--train-batches", type=int, nargs="*", default=[128, 384])
    parser.add_argument("--train-nodes", type=int, default=3)
    parser.add_argument("--train-repeats", type=int, default=20)
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    parser.add_argument("--compile", action="store_true",
                        help="also time the dense critic under compile_critic (compiles per shape: minutes)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, a few seconds (a smoke test)")
    parser.add_argument("--keep-freed-memory", action="store_true",
                        help="call sb3_marl_gnn.nn.keep_freed_memory() first (glibc keeps freed blocks)")
    args = parser.parse_args()
    if args.keep_freed_memory:
        from sb3_marl_gnn.nn import keep_freed_memory

        print(f"keep_freed_memory(): {keep_freed_memory()}")
    if args.quick:
        args.batches, args.nodes, args.repeats, args.warmup = [16], [3], 1, 1
        args.train_batches, args.train_repeats = [16], 1
    device = torch.device(args.device)
    torch.set_num_threads(1)
    start = time.perf_counter()

    print(machine_description())
    print()
    print("| n | batch | model | forward ms | forward+backward ms | dense speed-up vs PyG (fwd / fwd+bwd) |")
    print("| ---: | ---: | --- | ---: | ---: | ---: |")
    for n in args.nodes:
        for batch in args.batches:
            names = ("dense", "pyg", "mlp") + (("compiled",) if args.compile else ())
            result = bench_case(n, batch, repeats_for(n, batch, args.repeats), args.warmup, names, device)
            labels = {"dense": "QCritic dense", "pyg": "QCritic pyg", "mlp": "MlpQCritic",
                      "compiled": "QCritic dense, compile_critic"}
            for name in names:
                fwd, fb = result[name]
                label = labels[name]
                extra = ""
                if name in ("dense", "compiled"):
                    extra = f"{result['pyg'][0] / fwd:.2f}x / {result['pyg'][1] / fb:.2f}x"
                print(f"| {n} | {batch} | {label} | {fwd:.1f} | {fb:.1f} | {extra} |", flush=True)

    if args.train_batches:
        n = args.train_nodes
        print()
        print(f"MADDPG training shapes, n = {n}, forward+backward ms (median of {args.train_repeats}):")
        print()
        print("| batch | QCritic dense | MlpQCritic | dense / MLP |")
        print("| ---: | ---: | ---: | ---: |")
        for batch in args.train_batches:
            result = bench_case(
                n, batch, args.train_repeats, max(args.warmup, 2), names=("dense", "mlp"), device=device
            )
            dense_fb, mlp_fb = result["dense"][1], result["mlp"][1]
            print(f"| {batch} | {dense_fb:.2f} | {mlp_fb:.2f} | {dense_fb / mlp_fb:.1f}x |", flush=True)
        print()
        print(f"Actor loss, n = {n}: the n per-drone variants of B graphs, forward+backward to the actions, ms:")
        print()
        print("| B | n variants by hand through forward | QCritic.q_per_drone | speed-up |")
        print("| ---: | ---: | ---: | ---: |")
        for batch in args.train_batches[:1]:
            res = bench_actor_loss(n, batch, args.train_repeats, device)
            print(f"| {batch} | {res['expand']:.2f} | {res['q_per_drone']:.2f} | "
                  f"{res['expand'] / res['q_per_drone']:.2f}x |", flush=True)
    print()
    print(f"(total {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()

"""CPU time of one gradient step (``model.train``) of the study's MADDPGv2 (2v2 and 3v3), both teams learning,
both critics: the earlier per-team step, today's per-team step and the batched step of every team at once
(``batch_teams=True``, sb3_marl_gnn/maddpg/team_step.py), in one process, with each step's aten calls, FLOPs
and the matmul floor they imply.

Today's step: the optimiser's bookkeeping in few passes (``sb3_marl_gnn.common.optim``: ``_foreach``
gradient clipping and Polyak updates, one host sync per ``train`` call) and the actor loss's n per-drone
variants sharing what does not depend on the replaced action (``QCritic.q_per_drone``). The reference
(``_reference``) swaps the earlier code back in: SB3's per-tensor ``clip_grad_norm_`` and ``polyak_update``,
one ``.item()`` per logged value, and the n variants as n full critic calls on an expanded batch. Both are
timed in turn inside each repetition (the machine drifts between processes, not within a few seconds), on
the same model and replay buffer; the table gives the median ms per gradient step and the speed-up. Both
give the same parameters to 1e-5 of each tensor's scale after a few steps from the same state (checked first; the
bookkeeping alone is bit for bit, the shared variants are the same maths summed in another order).

The batched step (every learning team's networks stacked, one batched matmul per layer) is timed beside
them, as ``batched``; its parameters are checked against the per-team step's too. The floor is the step's
FLOPs (``torch.utils.flop_counter``) at the single-thread matmul rate measured in the same run (a
``(1152, 128) @ (128, 128)`` product, the graph critic's most common shape), and aten calls per step come
from ``torch.profiler``.

Usage::

    python benchmarks/train_step.py                # 2v2 and 3v3, batch 128, both critics (a few minutes)
    python benchmarks/train_step.py --device cuda  # the same on a GPU (wall time, synchronised)
    python benchmarks/train_step.py --quick        # 1v1, tiny networks, seconds (smoke test)
"""

from __future__ import annotations

import os
import sys

# One thread, set before torch is imported so that OpenMP/MKL pick it up too.
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import copy  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from _machine import cpu_model  # noqa: E402
from stable_baselines3.common.utils import polyak_update  # noqa: E402

import sb3_marl_gnn.maddpg.algo as maddpg_algo  # noqa: E402
from sb3_marl_gnn import MAPPO, MADDPGv2, make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.maddpg.policies import TeamPolicy, map_obs  # noqa: E402


def _clip_per_tensor(parameters: Any, max_norm: float) -> torch.Tensor:
    return torch.nn.utils.clip_grad_norm_(list(parameters), max_norm, foreach=False)


def _polyak_per_network(pairs: Any, tau: float) -> None:
    for params, targets in pairs:
        polyak_update(params, targets, tau)


def _means_item_by_item(groups: dict[Any, list[Any]], skip_nan: Any = frozenset()) -> dict[Any, float]:
    import math

    import numpy as np

    out = {}
    for key, values in groups.items():
        floats = [float(v.item()) if isinstance(v, torch.Tensor) else float(v) for v in values]  # a sync each
        if not floats:
            continue
        kind = key[0] if isinstance(key, tuple) else key
        if kind in skip_nan:
            if all(math.isnan(v) for v in floats):
                continue
            out[key] = float(np.nanmean(floats))
        else:
            out[key] = float(np.mean(floats))
    return out


def _variants_expanded(self: TeamPolicy, obs: Any, actions: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
    """The n per-drone variants as n full critic calls on an n-times expanded batch."""
    n = own.shape[-2]
    replace = torch.eye(n, dtype=torch.bool, device=actions.device)[:, None, :, None]
    joint = torch.where(replace, own.unsqueeze(0), actions.unsqueeze(0))
    return self.q_value(map_obs(lambda x: x.unsqueeze(0).expand(n, *x.shape), obs), joint)


@contextlib.contextmanager
def _reference() -> Iterator[None]:
    """The earlier per-team step in place of today's, for the ``with`` block."""
    saved = (maddpg_algo.clip_grad_norms, maddpg_algo.polyak_update_all, maddpg_algo.means_in_one_sync,
             TeamPolicy.q_per_drone)
    maddpg_algo.clip_grad_norms, maddpg_algo.polyak_update_all, maddpg_algo.means_in_one_sync = (
        _clip_per_tensor, _polyak_per_network, _means_item_by_item)
    TeamPolicy.q_per_drone = _variants_expanded
    try:
        yield
    finally:
        (maddpg_algo.clip_grad_norms, maddpg_algo.polyak_update_all, maddpg_algo.means_in_one_sync,
         TeamPolicy.q_per_drone) = saved


def build(policy: str, n: int, batch_size: int, quick: bool, device: str = "cpu") -> MADDPGv2:
    """A MADDPGv2 model of the study's n-v-n set-up (both teams learning) with a filled replay buffer."""
    env = make_defence_vec_env(n_envs=8, n_blue=n, n_red=n, seed=0, goal_conditioned=True)
    kwargs: dict[str, Any] = {}
    if quick:
        kwargs["policy_kwargs"] = {"net_arch": [16], "critic_kwargs": {"gnn_hidden": 8, "pool_hidden": 8,
                                                                      "action_hidden": 8, "head_hidden": 8}
                                   if policy == "GnnCriticPolicy" else {"hidden": 8, "action_hidden": 8,
                                                                        "head_hidden": 8}}
    model = MADDPGv2(policy, env, learning_teams=["blue", "red"], batch_size=batch_size, seed=0,
                     learning_starts=10_000_000, n_threads=1, device=device, **kwargs)  # collect only
    model.learn(8 * 30 * 2 * n * 4)  # ~4 games per copy: enough finished episodes for HER sampling
    return model


def _sync(model: MADDPGv2) -> None:
    if model.device.type == "cuda":
        torch.cuda.synchronize(model.device)


def time_steps(model: MADDPGv2, steps: int) -> float:
    """ms per gradient step of ``model.train(steps)``: CPU time on a CPU, synchronised wall time on a GPU."""
    cuda = model.device.type == "cuda"
    clock = time.perf_counter if cuda else time.process_time
    _sync(model)
    start = clock()
    model.train(gradient_steps=steps, batch_size=model.batch_size)
    _sync(model)
    return (clock() - start) * 1000 / steps


@contextlib.contextmanager
def _variant(model: MADDPGv2, name: str) -> Iterator[None]:
    """The step ``name`` (one of :data:`VARIANTS`) for the ``with`` block."""
    saved = model.batch_teams, model._stack_dtype
    model.batch_teams = name.startswith("batched")
    model._stack_dtype = torch.bfloat16 if name == "batched-bf16" else None
    try:
        with _reference() if name == "reference" else contextlib.nullcontext():
            yield
    finally:
        model.batch_teams, model._stack_dtype = saved


#: The earlier per-team step, today's (the CPU default), the batched step of every team (the CUDA default), and
#: the batched step with bfloat16 weights and activations on float32 master parameters (not an option).
VARIANTS = ("reference", "per-team", "batched", "batched-bf16")


def check_equal(model: MADDPGv2, steps: int, variant: str = "reference", tol: float = 1e-5) -> None:
    """``variant``'s step and today's per-team step give the same parameters (to ``tol`` of each tensor's
    largest value) after ``steps`` gradient steps from one state."""
    a, b = copy.deepcopy(model), copy.deepcopy(model)
    for m, name in ((a, "per-team"), (b, variant)):
        torch.manual_seed(1)
        np.random.seed(1)  # the buffers' sampling (their own generators are copied with the model)
        with _variant(m, name):
            m.train(gradient_steps=steps, batch_size=m.batch_size)
    before = model.policy.state_dict()
    after_a, after_b = a.policy.state_dict(), b.policy.state_dict()
    if all(torch.equal(before[k], after_a[k]) for k in before):
        raise SystemExit("the gradient steps changed no parameter: nothing was trained (no finished episode?)")
    for name in before:
        # Relative to the tensor's scale, not element by element: Adam divides each gradient by its own
        # running size, so a weight whose gradient is near 0 moves by about lr whatever the last bits of
        # that gradient are; elementwise rtol would flag such a weight for summation-order noise.
        diff = float((after_a[name] - after_b[name]).abs().max()) if after_a[name].numel() else 0.0
        scale = float(after_b[name].abs().max()) if after_b[name].numel() else 0.0
        if diff > tol * max(scale, 1e-2):
            raise SystemExit(f"the {variant} step and today's per-team step differ in {name} (max {diff:.2e}, "
                             f"tensor scale {scale:.2e})")


def aten_calls(model: MADDPGv2, steps: int) -> float:
    """aten operator calls per gradient step (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        model.train(gradient_steps=steps, batch_size=model.batch_size)
    return sum(e.count for e in prof.key_averages() if e.key.startswith("aten::")) / steps


def flops(model: MADDPGv2, steps: int) -> float:
    """FLOPs per gradient step (``torch.utils.flop_counter``: matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=steps, batch_size=model.batch_size)
    return counter.get_total_flops() / steps


def matmul_rate(device: str, quick: bool) -> float:
    """FLOP/s of a ``(1152, 128) @ (128, 128)`` matmul (one thread on a CPU), the best of a few timings."""
    x, w = torch.randn(1152, 128, device=device), torch.randn(128, 128, device=device)
    reps = 20 if quick else 400
    best = math.inf
    for _ in range(3 if quick else 5):
        if device != "cpu":
            torch.cuda.synchronize()
        start = time.perf_counter() if device != "cpu" else time.process_time()
        for _ in range(reps):
            torch.mm(x, w)
        if device != "cpu":
            torch.cuda.synchronize()
        best = min(best, (time.perf_counter() if device != "cpu" else time.process_time()) - start)
    return 2 * 1152 * 128 * 128 * reps / best


def build_mappo(policy: str, n: int, quick: bool, device: str = "cpu") -> MAPPO:
    """MAPPO at n-v-n with ``zoo_configs/mappo.yml``'s 3v3 settings (8 copies, 128-step rollouts, 5 epochs over 4
    minibatches, both teams learning) and one collected rollout to train on."""
    env = make_defence_vec_env(n_envs=8, n_blue=n, n_red=n, seed=0)
    kwargs: dict[str, Any] = {"n_steps": 128}
    if quick:
        # One epoch: the profiler's parse of a whole update's events was most of the smoke run (~70 s).
        kwargs = {"n_steps": 16, "n_epochs": 1, "policy_kwargs": {"net_arch": [16], "critic_kwargs": {
            "gnn_hidden": 8, "pool_hidden": 8, "head_hidden": 8} if policy == "GnnCriticPolicy" else {
            "hidden": 8, "head_hidden": 8}}}
    model = MAPPO(policy, env, learning_teams=["blue", "red"], seed=0, n_threads=1, device=device, **kwargs)
    model.learn(model.n_steps * env.num_envs)  # one rollout and its update: the buffer holds a rollout
    return model


def time_mappo_update(model: MAPPO, batched: bool) -> float:
    """ms per minibatch update of ``model.train()`` (every epoch's minibatches over the collected rollout)."""
    saved = model.batch_teams
    model.batch_teams = batched
    try:
        minibatches = model.n_epochs * -(-model.n_steps * model.rollout_buffer.n_copies // model._minibatch)
        cuda = model.device.type == "cuda"
        clock = time.perf_counter if cuda else time.process_time
        if cuda:
            torch.cuda.synchronize(model.device)
        start = clock()
        model.train()
        if cuda:
            torch.cuda.synchronize(model.device)
        return (clock() - start) * 1000 / minibatches
    finally:
        model.batch_teams = saved


def mappo_rows(args: argparse.Namespace) -> None:
    """MAPPO's minibatch update, one evaluation per team against every team's networks in one batched pass."""
    from torch.profiler import ProfilerActivity, profile

    # Rows are printed after all the profiling: the profiler logs to stderr, which would split the table.
    lines = ["", "| set-up | critic | per-team ms per minibatch | batched ms | batched / per-team | aten calls "
             "(per-team / batched) |", "|---|---|---|---|---|---|"]
    n = max(args.n)
    for policy in ("MlpCriticPolicy", "GnnCriticPolicy"):
        model = build_mappo(policy, n, args.quick, args.device)
        times: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(max(2, args.repeats // 2)):
            for batched in (False, True):
                times[batched].append(time_mappo_update(model, batched))
        calls = {}
        for batched in (False, True):
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                time_mappo_update(model, batched)
            minibatches = model.n_epochs * -(-model.n_steps * model.rollout_buffer.n_copies // model._minibatch)
            calls[batched] = sum(e.count for e in prof.key_averages() if e.key.startswith("aten::")) / minibatches
        per_team, batched = statistics.median(times[False]), statistics.median(times[True])
        lines.append(f"| MAPPO {n}v{n} | {policy} | {per_team:.1f} | {batched:.1f} | {per_team / batched:.2f}x | "
                     f"{calls[False]:,.0f} / {calls[True]:,.0f} |")
    print("\n".join(lines), flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[2, 3], help="drones per team (default: %(default)s)")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per timing")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="1v1, tiny networks, few steps (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.n, args.batch_size, args.steps, args.repeats = [1], 16, 3, 2
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device here (torch.cuda.is_available() is False)")
    torch.set_num_threads(1)
    rate = matmul_rate(args.device, args.quick)
    print(f"machine: {cpu_model()}, {platform.python_version()}, torch {torch.__version__}, 1 thread, "
          f"device {args.device}; matmul rate {rate / 1e9:.1f} GFLOP/s")
    print(f"MADDPGv2, both teams learning, batch {args.batch_size}, {args.steps} gradient steps per timing, median "
          f"of {args.repeats}, the variants in turn inside each repetition\n")
    lines = ["| set-up | critic | reference ms | per-team ms | batched ms | batched / per-team | batched bf16 ms | "
             "bf16 / per-team | aten calls (per-team / batched) | MFLOP per step | floor ms | floor share (per-team) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in args.n:
        for policy in ("MlpCriticPolicy", "GnnCriticPolicy"):
            model = build(policy, n, args.batch_size, args.quick, args.device)
            check_equal(model, 2, "reference")
            # Looser in float32: the graph critic's training turns summation-order noise into ~1e-5 within a
            # few steps (tests/maddpg/test_team_step.py holds the batched step to 1e-5 over 30 steps in float64).
            check_equal(model, 2, "batched", tol=1e-4)
            times: dict[str, list[float]] = {v: [] for v in VARIANTS}
            for _ in range(args.repeats):
                for variant in VARIANTS:
                    with _variant(model, variant):
                        times[variant].append(time_steps(model, args.steps))
            ms = {v: statistics.median(t) for v, t in times.items()}
            calls = {}
            for variant in ("per-team", "batched"):
                with _variant(model, variant):
                    calls[variant] = aten_calls(model, max(2, args.steps // 4))
            with _variant(model, "per-team"):
                work = flops(model, max(2, args.steps // 4))
            floor = work / rate * 1000
            lines.append(f"| {n}v{n} | {policy} | {ms['reference']:.1f} | {ms['per-team']:.1f} | {ms['batched']:.1f} | "
                         f"{ms['per-team'] / ms['batched']:.2f}x | {ms['batched-bf16']:.1f} | "
                         f"{ms['per-team'] / ms['batched-bf16']:.2f}x | {calls['per-team']:,.0f} / "
                         f"{calls['batched']:,.0f} | {work / 1e6:,.1f} | {floor:.1f} | {floor / ms['per-team']:.0%} |")
    print("\n".join(lines), flush=True)  # after the profiling (see mappo_rows)
    mappo_rows(args)


if __name__ == "__main__":
    main()

"""Torch threads and training speed: the README snippet's ``learn`` for the three algorithms at the library's
default (``n_threads=1``), at torch's own default (``n_threads=None``: one thread per core) and at 1 and 2
threads, each in a fresh process, in one run (docs/benchmarks.md, "Threads").

Each cell is the wall time of ``learn(timesteps)`` (the model and env built before the clock starts) as the
README writes it: MADDPG and MAPPO on the 3v3 game with 8 copies, MADDPGv2 on the 1v1 goal-mode game with
8 copies, graph critics. ``OMP_NUM_THREADS`` and friends are removed from the children's environment so
that torch's default is what a user gets.

    python benchmarks/thread_defaults.py [--timesteps 3000] [--repeats 1]
    python benchmarks/thread_defaults.py --quick   # 100 timesteps, MADDPG, the default and n_threads=1 only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

from _machine import cpu_model

#: ``(label, n_threads argument or "default" for none given)``
SETTINGS: tuple[tuple[str, object], ...] = (
    ("library default (n_threads=1)", "default"),
    ("n_threads=None (torch's default)", None),
    ("n_threads=1", 1),
    ("n_threads=2", 2),
)

_CHILD = r"""
import json, sys, time
import torch
from sb3_marl_gnn import MADDPG, MADDPGv2, MAPPO, make_defence_vec_env
algo, setting, timesteps = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
kwargs = {} if setting == "default" else {"n_threads": setting}
if algo == "MADDPGv2":
    env = make_defence_vec_env(n_envs=8, goal_conditioned=True, seed=0)
else:
    env = make_defence_vec_env(n_envs=8, n_blue=3, n_red=3, seed=0)
cls = {"MADDPG": MADDPG, "MADDPGv2": MADDPGv2, "MAPPO": MAPPO}[algo]
extra = {"learning_starts": min(1000, timesteps // 2)} if algo != "MAPPO" else {"n_steps": 32}
model = cls("GnnCriticPolicy", env, seed=0, **extra, **kwargs)
t0 = time.perf_counter()
model.learn(timesteps)
print(json.dumps({"seconds": time.perf_counter() - t0, "threads_after": torch.get_num_threads()}))
"""


def run_one(algo: str, setting: object, timesteps: int) -> float:
    """Seconds of one ``learn`` in a fresh process."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", _CHILD, algo, json.dumps(setting), str(timesteps)],
                         env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{algo} {setting}: {out.stderr[-2000:]}")
    return float(json.loads(out.stdout.strip().splitlines()[-1])["seconds"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=3000, help="timesteps of each learn (default 3000)")
    parser.add_argument("--repeats", type=int, default=1, help="processes per cell; the median is shown")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: 100 timesteps, MADDPG, the default and n_threads=1 only")
    args = parser.parse_args()
    timesteps = 100 if args.quick else args.timesteps
    algos = ("MADDPG",) if args.quick else ("MADDPG", "MADDPGv2", "MAPPO")
    # Several threads on a busy 2-core machine can take minutes: the smoke run leaves them out.
    settings = (SETTINGS[0], SETTINGS[2]) if args.quick else SETTINGS
    print(f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{timesteps} timesteps per learn, median of {args.repeats}")
    print("| setting | " + " | ".join(f"{a} (s)" for a in algos) + " |")
    print("|---|" + "---|" * len(algos))
    for label, setting in settings:
        cells = [statistics.median(run_one(a, setting, timesteps) for _ in range(args.repeats)) for a in algos]
        print(f"| {label} | " + " | ".join(f"{c:.1f}" for c in cells) + " |", flush=True)


if __name__ == "__main__":
    main()

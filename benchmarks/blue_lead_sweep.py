"""How beatable is the scripted blue? A sweep over its ``lead_steps`` in 1v1.

For each lead (how many steps ahead blue aims along the red's relative velocity), plays the scripted
red and a family of open-loop *feinting* reds against it: fly at ``angle`` radians off the bearing to
the origin until step ``t_switch``, then head straight in. Reports the scripted red's win rate and
the best feint's. A fixed opponent no red strategy can beat gives a learning red nothing to find;
this table is why ``scripted_blue`` leads by one step by default (docs/benchmarks.md, section 2).

    python benchmarks/blue_lead_sweep.py [--episodes 400] [--markdown PATH] [--quick]

Deterministic (episode ``i`` is the first game of copy ``i`` of a VecEnv seeded 0); a few seconds.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from sb3_marl_gnn import evaluate_teams, make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.envs.heuristics import feinting_red, scripted_blue  # noqa: E402

LEADS = (0.0, 1.0, 2.0, 3.0)
SWITCH_STEPS = (3, 6, 10, 15)
ANGLES = (0.8, 1.2, 1.57)

def sweep(episodes: int) -> list[dict[str, float]]:
    env = make_defence_vec_env(n_envs=min(episodes, 200), n_blue=1, n_red=1, seed=0)
    config = env.config
    rows = []
    for lead in LEADS:
        def blue(obs: np.ndarray, lead: float = lead) -> np.ndarray:
            return scripted_blue(obs, config, lead_steps=lead)

        scripted = evaluate_teams({"blue": blue, "red": "heuristic"}, env, n_episodes=episodes)["red"]["win_rate"]
        best = (-1.0, 0, 0.0)
        for t_switch, angle in itertools.product(SWITCH_STEPS, ANGLES):
            def red(obs: np.ndarray, t_switch: int = t_switch, angle: float = angle) -> np.ndarray:
                return feinting_red(obs, config, t_switch, angle)

            rate = evaluate_teams({"blue": blue, "red": red}, env, n_episodes=episodes)["red"]["win_rate"]
            best = max(best, (rate, t_switch, angle))
        rows.append({"lead": lead, "scripted": scripted, "best": best[0], "t_switch": best[1], "angle": best[2]})
        print(rows[-1], flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=400, help="games per (lead, red) pair (default 400)")
    parser.add_argument("--markdown", metavar="PATH", default=None, help="also write the table here")
    parser.add_argument("--quick", action="store_true", help="tiny run (seconds): 10 games per cell")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes = 10
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    rows = sweep(args.episodes)
    lines = ["| blue `lead_steps` | scripted red win rate | best feinting red win rate | its switch step, angle |",
             "| ---: | ---: | ---: | --- |"]
    for r in rows:
        lines.append(f"| {r['lead']:g} | {r['scripted']:.3f} | {r['best']:.3f} | {r['t_switch']}, {r['angle']} |")
    n_feints = len(SWITCH_STEPS) * len(ANGLES)
    table = "\n".join(lines) + f"\n\n1v1, 30-step limit, {args.episodes} games per cell, {n_feints} feints tried."
    print(table)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

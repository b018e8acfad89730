"""Outcome rates of the scripted heuristics against each other and against a passive team.

For each matchup (scripted blue vs scripted red, passive blue vs scripted red, scripted blue vs
passive red) and each size (1v1, 2v2, 3v3 by default), plays ``--episodes`` episodes with the
``--max-cycles`` step limit on ``make_defence_vec_env`` with one copy per episode: episode ``i`` is the
first episode of copy ``i``, seeded ``seed + i`` (see :func:`sb3_marl_gnn.demo.play_scripted`). Reports
the fraction of each outcome with its binomial standard error ``sqrt(p (1 - p) / n)``, the mean episode
length and the mean number of tags.

Usage::

    python benchmarks/scripted_outcomes.py                             # 1000 episodes each
    python benchmarks/scripted_outcomes.py --episodes 200 --markdown out/scripted_outcomes.md
    python benchmarks/scripted_outcomes.py --quick                     # 20 episodes each (a smoke test)
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# Run from a checkout without installing: put the repository root on the path.
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from sb3_marl_gnn.demo import END_OUTCOMES, play_scripted  # noqa: E402

MATCHUPS: tuple[tuple[str, str], ...] = (("scripted", "scripted"), ("passive", "scripted"), ("scripted", "passive"))


def parse_size(text: str) -> tuple[int, int]:
    """``"3v2"`` -> ``(3, 2)``."""
    try:
        blue, red = (int(x) for x in text.lower().split("v"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 3v3, got {text!r}") from None
    return blue, red


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per matchup and size (default 1000)")
    parser.add_argument("--max-cycles", type=int, default=30, help="episode time limit (default 30)")
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=[(1, 1), (2, 2), (3, 3)],
                        help="team sizes, e.g. 1v1 2v2 3v3 (default)")
    parser.add_argument("--seed", type=int, default=0, help="episode i is seeded seed + i (default 0)")
    parser.add_argument("--markdown", metavar="PATH", default=None, help="also write the table (markdown) here")
    parser.add_argument("--quick", action="store_true", help="tiny run (seconds): 20 episodes per row")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes = 20
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")

    header = ("| blue | red | size | " + " | ".join(END_OUTCOMES) + " | mean length | mean tags |")
    lines = [header, "| --- | --- | --- | " + " | ".join("---:" for _ in END_OUTCOMES) + " | ---: | ---: |"]
    start = time.perf_counter()
    for blue, red in MATCHUPS:
        for n_blue, n_red in args.sizes:
            res = play_scripted(n_blue, n_red, episodes=args.episodes, seed=args.seed, max_cycles=args.max_cycles,
                                blue=blue, red=red)
            cells = [f"{res['fractions'][o]:.3f} ± {res['std_errors'][o]:.3f}" for o in END_OUTCOMES]
            lines.append(f"| {blue} | {red} | {n_blue}v{n_red} | " + " | ".join(cells)
                         + f" | {res['mean_length']:.2f} | {res['mean_tags']:.2f} |")
            print(lines[-1], flush=True)
    note = (f"{args.episodes} episodes per row (seeds {args.seed}..{args.seed + args.episodes - 1}), "
            f"{args.max_cycles}-step limit; fraction ± binomial standard error; "
            f"{time.perf_counter() - start:.1f} s in all.")
    md = "\n".join(lines)
    print("\n" + md + "\n\n" + note)
    if args.markdown:
        os.makedirs(os.path.dirname(os.path.abspath(args.markdown)), exist_ok=True)
        with open(args.markdown, "w") as f:
            f.write(md + "\n\n" + note + "\n")
        print(f"wrote {args.markdown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The train-size x eval-size matrix of blue's win rate against the scripted red, from zoo run folders.

Every run folder of each group (``<folder>/<algo>/Defence-<N>v<M>-v0_<k>``, trained by ``zoo train``) has its
final model evaluated at each size of ``--sizes`` on the same fixed games (one seed per size), and so has an
untrained model of the first group's settings at each size (``--untrained-seeds`` fresh models: the floor
the scripted red gives away, which grows with the team size). Per group, training size and evaluation
size the table gives the IQM over runs with its 95 % stratified-bootstrap interval; where the first group
also has runs trained *at* the evaluation size (from scratch), the normalised transfer score

    (zero-shot - untrained) / (from-scratch - untrained)

with a bootstrap interval (the three sets of runs resampled independently, IQM of each, 2,000 resamples:
``zoo.study.transfer_report.transfer_score``, the study report's own).
A model whose actor reads one team size only (``actor="mlp"``) is evaluated at its own size only.

Usage (docs/transfer.md has the runs' commands)::

    python benchmarks/transfer_matrix.py --group "entity, graph critic=logs/entity_gnn" \\
        --group "entity, MLP critic=logs/entity_mlp" --out docs/data/transfer --fig docs/img/transfer_matrix
    python benchmarks/transfer_matrix.py --measured docs/data/transfer/scores.json \\
        --group "entity + count, graph critic=logs/entity_count_gnn" --out docs/data/transfer   # add a group
    python benchmarks/transfer_matrix.py --quick    # two tiny zoo runs, three sizes (the smoke test)
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"  # one thread, before torch is imported
os.environ["MKL_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_model  # noqa: E402

from sb3_marl_gnn import evaluate_teams, make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.zoo.intervals import aggregate_estimates, format_estimate  # noqa: E402
from sb3_marl_gnn.zoo.registry import get_algo_class  # noqa: E402
from sb3_marl_gnn.zoo.study.transfer_report import transfer_score  # noqa: E402

torch.set_num_threads(1)
RUN = re.compile(r"^Defence-(\d+)v(\d+)-v0_(\d+)$")


def run_folders(folder: Path) -> list[tuple[str, str, Path]]:
    """``(algo, "NvM", final model)`` of every finished run under ``folder`` (``<algo>/<EnvId>_<k>``)."""
    out = []
    for algo_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        for run in sorted(algo_dir.iterdir()):
            match = RUN.match(run.name)
            final = run / f"{run.name.rsplit('_', 1)[0]}.zip"
            if match and final.is_file():
                out.append((algo_dir.name, f"{match.group(1)}v{match.group(2)}", final))
    return out


def win_rate(model: Any, size: str, episodes: int, n_envs: int, seed: int, team: str = "blue") -> float:
    """``team``'s win rate at ``size`` against the scripted other team, on the fixed games of ``seed``, in the
    default game (reward options such as shaping change no outcome). The other team is scripted explicitly, so
    a model in which both teams learnt is read against the scripted opponent, not against itself."""
    n_blue, n_red = (int(x) for x in size.split("v"))
    env = make_defence_vec_env(n_envs=n_envs, n_blue=n_blue, n_red=n_red, seed=seed)
    other = "red" if team == "blue" else "blue"
    return float(evaluate_teams(model, env, n_episodes=episodes, opponents={other: "heuristic"})[team]["win_rate"])


def plays_any_size(model: Any) -> bool:
    return bool(getattr(model.policy, "size_free", False))


def untrained(template: Any, size: str, seed: int) -> Any:
    """A fresh model of ``template``'s class and policy settings at ``size``, seeded (no training)."""
    n_blue, n_red = (int(x) for x in size.split("v"))
    env = make_defence_vec_env(n_envs=2, n_blue=n_blue, n_red=n_red, seed=seed)
    return type(template)(template.policy_class, env, policy_kwargs=dict(template.policy_kwargs), seed=seed,
                          learning_teams=template.learning_teams, opponent="heuristic")


def quick_runs(folder: Path) -> list[str]:
    """Two tiny zoo runs (MAPPO, entity actors) at 1v1 and 2v2, for the smoke test."""
    from sb3_marl_gnn.zoo.cli import main as zoo

    small = ("policy_kwargs:dict(actor='entity', entity_kwargs=dict(embed_dim=8, heads=2), net_arch=[16], "
             "critic_kwargs=dict(gnn_hidden=8, pool_hidden=8, head_hidden=8))")
    for env in ("Defence-1v1-v0", "Defence-2v2-v0"):
        zoo(["train", "--algo", "mappo", "--env", env, "-f", str(folder), "-n", "256", "--eval-freq", "-1",
             "--table-episodes", "0", "--no-plot", "--verbose", "0", "--env-kwargs", "max_cycles:10",
             "-params", small, "n_envs:4", "n_steps:16", "batch_size:16"])
    return [f"tiny entity={folder}"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--group", action="append", default=[], metavar="NAME=FOLDER",
                        help="a group of zoo run folders (the first one's runs are also the from-scratch reference)")
    parser.add_argument("--sizes", nargs="+", default=["1v1", "2v2", "3v3", "4v4", "5v5", "3v5", "5v3"])
    parser.add_argument("--episodes", type=int, default=200, help="games per model and size")
    parser.add_argument("--n-envs", type=int, default=50, help="game copies of an evaluation env")
    parser.add_argument("--seed", type=int, default=20_000, help="seed of the evaluation games")
    parser.add_argument("--untrained-seeds", type=int, default=5, help="fresh models per size for the floor")
    parser.add_argument("--out", default=None, help="folder for scores.json and matrix.md")
    parser.add_argument("--fig", default=None, help="heatmap path without suffix (.png and .svg are written)")
    parser.add_argument("--quick", action="store_true", help="two tiny runs, three sizes, 4 games (smoke test)")
    parser.add_argument("--cache", default=None, help="JSON file of win rates already measured (model file, size, "
                        "games, seed): a run evaluated once is not played again")
    parser.add_argument("--team", default="blue", choices=["blue", "red"],
                        help="the learning team whose win rate is measured (the runs' learning team)")
    parser.add_argument("--measured", default=None, metavar="SCORES_JSON",
                        help="a scores.json this script wrote: its groups' win rates and untrained floor are taken as "
                             "they are (same --sizes, --episodes, --n-envs, --seed), its first group stays the "
                             "from-scratch reference, and the --group folders are evaluated and added (to the "
                             "earlier group of the same name, if any)")
    args = parser.parse_args()
    tmp = None
    if args.quick:
        tmp = tempfile.TemporaryDirectory()
        args.group = quick_runs(Path(tmp.name))
        args.sizes, args.episodes, args.n_envs, args.untrained_seeds = ["1v1", "2v2", "3v3"], 4, 4, 2
    if not args.group:
        parser.error("give at least one --group NAME=FOLDER")
    groups = [g.split("=", 1) for g in args.group]
    scores: list[dict[str, Any]] = []
    measured_floor: dict[str, np.ndarray] = {}
    if args.measured:
        earlier = json.loads(Path(args.measured).read_text())
        missing = sorted(set(args.sizes) - set(earlier["untrained"]))
        if missing:
            parser.error(f"{args.measured} has no untrained floor at {missing}: evaluate those sizes again")
        scores = list(earlier["scores"])
        measured_floor = {size: np.array(earlier["untrained"][size]) for size in args.sizes}
        earlier_groups = list(dict.fromkeys(r["group"] for r in scores))
        # A --group of an earlier group's name adds its runs to that group (e.g. from-scratch runs at more sizes).
        groups = [[g, args.measured] for g in earlier_groups] + groups
    cache_path = Path(args.cache) if args.cache else None
    cache = json.loads(cache_path.read_text()) if cache_path is not None and cache_path.is_file() else {}
    template = None
    for name, folder in groups:
        if folder == args.measured:
            continue  # taken from the file
        for algo, trained_at, path in run_folders(Path(folder)):
            model = get_algo_class(algo).load(path)
            template = template or model
            for size in args.sizes if plays_any_size(model) else [trained_at]:
                key = f"{path.resolve()}|{path.stat().st_mtime_ns}|{size}|{args.episodes}|{args.n_envs}|{args.seed}"
                key += "" if args.team == "blue" else f"|{args.team}"
                if key not in cache:
                    cache[key] = win_rate(model, size, args.episodes, args.n_envs, args.seed, args.team)
                    if cache_path is not None:
                        cache_path.write_text(json.dumps(cache, indent=0))
                scores.append({"group": name, "trained": trained_at, "eval": size, "run": str(path.parent.name),
                               "win_rate": cache[key]})
            print(f"evaluated {name} {path.parent.name}", file=sys.stderr, flush=True)
    if template is None:
        raise SystemExit("no finished run found in the groups' folders")
    floor = dict(measured_floor)
    for size in [] if measured_floor else args.sizes:
        values = []
        for s in range(args.untrained_seeds):
            key = f"untrained|{template.policy_class.__name__}|{template.policy_kwargs}|{size}|{s}|{args.episodes}|" \
                  f"{args.n_envs}|{args.seed}" + ("" if args.team == "blue" else f"|{args.team}")
            if key not in cache:
                cache[key] = win_rate(untrained(template, size, s), size, args.episodes, args.n_envs, args.seed,
                                      args.team)
                if cache_path is not None:
                    cache_path.write_text(json.dumps(cache, indent=0))
            values.append(cache[key])
        floor[size] = np.array(values)
    report(scores, floor, groups, args)
    if tmp is not None:
        tmp.cleanup()


def cells(scores: list[dict[str, Any]], group: str, trained: str, size: str) -> np.ndarray:
    return np.array([r["win_rate"] for r in scores if (r["group"], r["trained"], r["eval"]) == (group, trained, size)])


def report(scores: list[dict[str, Any]], floor: dict[str, np.ndarray], groups: list[list[str]],
           args: argparse.Namespace) -> None:
    """Print the matrix and the transfer scores; write them (and the heatmap) where asked."""
    sizes, first = args.sizes, groups[0][0]
    names = [g for g, _ in groups]
    rows = sorted({(r["group"], r["trained"]) for r in scores}, key=lambda k: (names.index(k[0]), k[1]))
    other = "red" if args.team == "blue" else "blue"
    lines = [f"{args.team.capitalize()}'s win rate against the scripted {other}: IQM over runs "
             f"[95 % stratified-bootstrap interval], "
             f"{args.episodes} games per run and size (seed {args.seed}); {cpu_model()}", "",
             "| group | trained at | runs | " + " | ".join(sizes) + " |", "|---|---|---|" + "---|" * len(sizes)]
    matrix = np.full((len(rows) + 1, len(sizes)), np.nan)
    for i, (group, trained) in enumerate(rows):
        parts = []
        for j, size in enumerate(sizes):
            values = cells(scores, group, trained, size)
            if len(values) == 0:
                parts.append("-")
                continue
            est = aggregate_estimates(values[:, None], reps=2000)[0]["iqm"]
            matrix[i, j] = est.point
            parts.append(format_estimate(est, 2))
        n_runs = max(len(cells(scores, group, trained, s)) for s in sizes)
        lines.append(f"| {group} | {trained} | {n_runs} | " + " | ".join(parts) + " |")
    untrained_parts = []
    for j, size in enumerate(sizes):
        est = aggregate_estimates(floor[size][:, None], reps=2000)[0]["iqm"]
        matrix[-1, j] = est.point
        untrained_parts.append(format_estimate(est, 2))
    lines.append(f"| untrained ({first}'s settings) | - | {len(floor[sizes[0]])} | " + " | ".join(untrained_parts)
                 + " |")
    lines += ["", f"Normalised transfer score (zero-shot - untrained) / (from-scratch - untrained), from-scratch: "
                  f"{first} trained at the evaluation size; point [95 % bootstrap interval]", "",
              "| group | trained at | " + " | ".join(sizes) + " |", "|---|---|" + "---|" * len(sizes)]
    for group, trained in rows:
        parts = []
        for size in sizes:
            zero, scratch = cells(scores, group, trained, size), cells(scores, first, size, size)
            if size == trained or len(zero) == 0 or len(scratch) == 0:
                parts.append("-")
                continue
            # The study report's score and interval (one definition): IQMs, the three sets resampled apart.
            est = transfer_score(zero, floor[size], scratch, reps=2000, seed=0, confidence=0.95)
            if "reason" in est:
                parts.append("n/a")
            elif est["low"] is None:
                parts.append(f"{est['point']:.2f}")
            else:
                parts.append(f"{est['point']:.2f} [{est['low']:.2f}, {est['high']:.2f}]")
        if any(p != "-" for p in parts):
            lines.append(f"| {group} | {trained} | " + " | ".join(parts) + " |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "scores.json").write_text(json.dumps({"scores": scores, "untrained": {k: v.tolist() for k, v in
                                                                                   floor.items()}}, indent=1))
        (out / "matrix.md").write_text(text + "\n")
    if args.fig:
        heatmap(matrix, [f"{g}, {t}" for g, t in rows] + ["untrained"], sizes, args.fig,
                label=f"{args.team} win rate vs scripted {other} (IQM)")


def heatmap(matrix: np.ndarray, row_labels: list[str], sizes: list[str], path: str,
            label: str = "blue win rate vs scripted red (IQM)") -> None:
    """The IQM matrix as a heatmap, written as ``path``.png and ``path``.svg."""
    from sb3_marl_gnn.zoo.plots import load_pyplot, save_figure

    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(1.1 * len(sizes) + 3.5, 0.5 * len(row_labels) + 1.5))
    image = ax.imshow(matrix, vmin=0, vmax=1, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(sizes)), sizes)
    ax.set_yticks(range(len(row_labels)), row_labels)
    ax.set_xlabel("evaluation size (blue v red)")
    for (i, j), value in np.ndenumerate(matrix):
        if np.isfinite(value):
            ax.text(j, i, f"{value:.2f}", ha="center", va="center", color="white" if value < 0.6 else "black")
    fig.colorbar(image, ax=ax, label=label)
    save_figure(fig, Path(path))  # path.png and path.svg


if __name__ == "__main__":
    main()

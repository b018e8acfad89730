"""Head to head at one team size: blue-learning zoo runs (trained at any size) against red-learning zoo runs
trained from scratch at that size (issue 34's cross-play target).

Every final blue model of each ``--blue`` group (moved to ``--size`` with ``played_at`` if it was trained
elsewhere: the transferred team) plays every final red model of the ``--red`` folder trained at ``--size``
(the from-scratch red), both deterministic, on the same fixed games (``--episodes`` games on ``--n-envs``
copies, env seed ``--seed``, the default game at that size), through the library's own head-to-head path:
``evaluate_teams({"blue": blue, "red": red}, env)`` (frozen models as each team's driver). Untrained blue
models of the first blue run's settings (``--untrained-seeds``) play the same reds: the floor.

Per blue group and training size the table gives blue's win rate over the ``n_blue x n_red`` seed pairs:
the IQM with a 95 % stratified-bootstrap interval (rliable's: the red opponents are the strata, the blue runs
are resampled within each; the same statistic as rliable's ``aggregate_iqm`` over a runs x tasks matrix), the
IQM of red's win rate (the rest of the games ran out of time), and, beside the group trained at ``--size``
(the from-scratch blue), the probability that a blue run of the row beats a from-scratch blue run against
the same red (rliable's probability of improvement, the reds as tasks). The JSON also holds every pair's
numbers and an interval from a two-way bootstrap (blue and red runs both resampled), which also counts
the variation between red seeds.

With ``--exclude-partners`` a blue run never plays the red of its own run (a both-teams run's model in both
``--blue`` and ``--red``): those pairs are left out (NaN in the matrices), and every statistic is taken over
the pairs played (the stratified bootstrap resamples, within each red column, the blue runs that played it).

Usage (docs/transfer.md, "Head to head", has the runs' commands)::

    python benchmarks/cross_play.py --size 5v5 --red /work/runs/entity_red_gnn \\
        --blue "entity, graph critic=/work/runs/entity_gnn" --out docs/data/transfer/cross_play_5v5
    python benchmarks/cross_play.py --quick    # three tiny zoo runs at 1v1 and 2v2 (the smoke test)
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
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_model  # noqa: E402

from sb3_marl_gnn import evaluate_teams, make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.zoo.intervals import (  # noqa: E402
    Estimate,
    format_estimate,
    iqm,
    poi_statistic,
    probability_of_improvement,
    rliable_modules,
    seeded_global_numpy,
)
from sb3_marl_gnn.zoo.registry import get_algo_class  # noqa: E402

torch.set_num_threads(1)
RUN = re.compile(r"^Defence-(\d+)v(\d+)-v0_(\d+)$")


def run_folders(folder: Path) -> list[tuple[str, str, Path]]:
    """``(algo, "NvM", final model)`` of every finished run under ``folder`` (``<algo>/<EnvId>_<k>``)."""
    out = []
    for algo_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        for run in sorted(algo_dir.iterdir(), key=lambda p: (len(p.name), p.name)):
            match = RUN.match(run.name)
            final = run / f"{run.name.rsplit('_', 1)[0]}.zip"
            if match and final.is_file():
                out.append((algo_dir.name, f"{match.group(1)}v{match.group(2)}", final))
    return out


def game(size: str, n_envs: int, seed: int) -> Any:
    n_blue, n_red = (int(x) for x in size.split("v"))
    return make_defence_vec_env(n_envs=n_envs, n_blue=n_blue, n_red=n_red, seed=seed)


def at_size(model: Any, env: Any) -> Any:
    """``model`` itself at its own team sizes, else a copy moved to ``env``'s (``played_at``)."""
    if dict(model._team_sizes) == dict(env.team_layout.team_sizes):
        return model
    return model.played_at(env)


def head_to_head(blue: Any, red: Any, size: str, episodes: int, n_envs: int, seed: int) -> dict[str, float]:
    """Both teams' win rates, ``blue``'s model driving blue and ``red``'s driving red, on the games of ``seed``."""
    env = game(size, n_envs, seed)
    result = evaluate_teams({"blue": at_size(blue, env), "red": at_size(red, env)}, env, n_episodes=episodes)
    env.close()
    return {"blue_win_rate": float(result["blue"]["win_rate"]), "red_win_rate": float(result["red"]["win_rate"]),
            "episodes": int(result["blue"]["episodes"])}


def untrained(template: Any, size: str, seed: int) -> Any:
    """A fresh model of ``template``'s class and policy settings at ``size``, seeded (no training)."""
    env = game(size, 2, seed)
    return type(template)(template.policy_class, env, policy_kwargs=dict(template.policy_kwargs), seed=seed,
                          learning_teams=template.learning_teams, opponent="heuristic")


def pooled_iqm(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> Estimate:
    """IQM of every value of ``scores`` ``(n_blue_runs, n_red_runs)`` with rliable's stratified-bootstrap interval
    (the blue runs resampled within each red column), 95 %."""
    library, _ = rliable_modules()
    with seeded_global_numpy(seed):
        point, interval = library.get_interval_estimates(
            {"s": scores}, lambda s: np.array([iqm(s.reshape(-1))]), reps=reps, confidence_interval_size=0.95)
    lo, hi = np.asarray(interval["s"]).reshape(2)
    return Estimate(float(np.asarray(point["s"]).reshape(-1)[0]), float(lo), float(hi))


def masked_iqm(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> Estimate:
    """:func:`pooled_iqm` for a matrix with pairs left out (NaN): the IQM of the values played, with a
    stratified-bootstrap interval that resamples, within each red column, the blue runs that played it; 95 %.

    Shapes:
        ``scores``: ``(n_blue_runs, n_red_runs)``, NaN where a pair was not played.
    """
    columns = [col[~np.isnan(col)] for col in scores.T]
    if any(c.size == 0 for c in columns):
        raise ValueError("every red run needs at least one blue run that played it")
    rng = np.random.default_rng(seed)
    stats = [iqm(np.concatenate([c[rng.integers(0, c.size, c.size)] for c in columns])) for _ in range(reps)]
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return Estimate(float(iqm(np.concatenate(columns))), float(lo), float(hi))


def masked_poi(scores_x: np.ndarray, scores_y: np.ndarray, reps: int = 2000, seed: int = 0) -> Estimate:
    """P(a run of X beats a run of Y against the same red) over the pairs played (NaN: left out): per red column
    (#(x > y) + #(x = y) / 2) / (n_x n_y) over its played runs, averaged over the columns, as rliable's
    probability of improvement; the interval resamples X's and Y's played runs within each column, 95 %.

    Shapes:
        ``scores_x``: ``(n_x, n_red_runs)``; ``scores_y``: ``(n_y, n_red_runs)``; NaN where not played.
    """
    xs = [col[~np.isnan(col)] for col in scores_x.T]
    ys = [col[~np.isnan(col)] for col in scores_y.T]

    def statistic(pairs: list[tuple[np.ndarray, np.ndarray]]) -> float:
        # each red column is its own task of rliable's statistic, over the runs that played it
        return float(np.mean([poi_statistic(x[:, None], y[:, None]) for x, y in pairs]))

    rng = np.random.default_rng(seed)
    stats = [statistic([(x[rng.integers(0, x.size, x.size)], y[rng.integers(0, y.size, y.size)])
                        for x, y in zip(xs, ys)]) for _ in range(reps)]
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return Estimate(statistic(list(zip(xs, ys))), float(lo), float(hi))


def two_way_iqm(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> Estimate:
    """IQM of ``scores`` with a percentile interval from resampling blue runs (rows) and red runs (columns)
    independently, 95 %. Pairs not played (NaN) are left out of every resample."""
    rng = np.random.default_rng(seed)
    n_b, n_r = scores.shape

    def played(values: np.ndarray) -> np.ndarray:
        flat = values.reshape(-1)
        return flat[~np.isnan(flat)]

    stats = [iqm(played(scores[np.ix_(rng.integers(0, n_b, n_b), rng.integers(0, n_r, n_r))]))
             for _ in range(reps)]
    stats = [s for s in stats if not np.isnan(s)]  # a resample may hold no played pair
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return Estimate(float(iqm(played(scores))), float(lo), float(hi))


def quick_runs(folder: Path) -> tuple[list[str], str]:
    """Three tiny zoo runs (MAPPO, entity actors): blue at 1v1 and 2v2, red at 2v2, for the smoke test."""
    from sb3_marl_gnn.zoo.cli import main as zoo

    small = ("policy_kwargs:dict(actor='entity', entity_kwargs=dict(embed_dim=8, heads=2), net_arch=[16], "
             "critic_kwargs=dict(gnn_hidden=8, pool_hidden=8, head_hidden=8))")
    common = ["-n", "256", "--eval-freq", "-1", "--table-episodes", "0", "--no-plot", "--verbose", "0",
              "--env-kwargs", "max_cycles:10"]
    for env in ("Defence-1v1-v0", "Defence-2v2-v0"):
        zoo(["train", "--algo", "mappo", "--env", env, "-f", str(folder / "blue"), *common,
             "-params", small, "n_envs:4", "n_steps:16", "batch_size:16"])
    zoo(["train", "--algo", "mappo", "--env", "Defence-2v2-v0", "-f", str(folder / "red"), *common,
         "-params", small, "n_envs:4", "n_steps:16", "batch_size:16", "learning_teams:['red']"])
    return [f"tiny entity={folder / 'blue'}"], str(folder / "red")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="5v5", help="the team size of the games (NvM)")
    parser.add_argument("--red", default=None, metavar="FOLDER",
                        help="zoo run folders of red-learning runs; those trained at --size are the opponents")
    parser.add_argument("--blue", action="append", default=[], metavar="NAME=FOLDER",
                        help="a group of blue-learning zoo run folders (every run, any training size)")
    parser.add_argument("--episodes", type=int, default=200, help="games per pair")
    parser.add_argument("--n-envs", type=int, default=50, help="game copies of the evaluation env")
    parser.add_argument("--seed", type=int, default=20_000, help="seed of the evaluation games")
    parser.add_argument("--untrained-seeds", type=int, default=5, help="untrained blue models for the floor")
    parser.add_argument("--out", default=None, help="folder for cross_play.json and cross_play.md")
    parser.add_argument("--cache", default=None, help="JSON file of pairs already played (model files, size, "
                        "games, seed): a pair played once is not played again")
    parser.add_argument("--exclude-partners", action="store_true",
                        help="a blue run does not play the red of its own run (both-teams runs in --blue and --red)")
    parser.add_argument("--quick", action="store_true", help="three tiny runs at 2v2, 4 games a pair (smoke test)")
    args = parser.parse_args()
    tmp = None
    if args.quick:
        tmp = tempfile.TemporaryDirectory()
        args.blue, args.red = quick_runs(Path(tmp.name))
        args.size, args.episodes, args.n_envs, args.untrained_seeds = "2v2", 4, 4, 2
    if not args.blue or not args.red:
        parser.error("give --red FOLDER and at least one --blue NAME=FOLDER")
    reds = [(path, get_algo_class(algo).load(path)) for algo, trained, path in run_folders(Path(args.red))
            if trained == args.size]
    if not reds:
        raise SystemExit(f"no finished red run trained at {args.size} under {args.red}")
    for path, model in reds:
        if "red" not in model.learning_teams:
            raise SystemExit(f"{path} learnt {list(model.learning_teams)}, not red")
    cache_path = Path(args.cache) if args.cache else None
    cache = json.loads(cache_path.read_text()) if cache_path is not None and cache_path.is_file() else {}

    def key_of(path: Path) -> str:
        return f"{path.resolve()}|{path.stat().st_mtime_ns}"

    pairs: list[dict[str, Any]] = []
    template = None
    started = time.process_time()
    for name, folder in (g.split("=", 1) for g in args.blue):
        for algo, trained, path in run_folders(Path(folder)):
            blue = get_algo_class(algo).load(path)
            if "blue" not in blue.learning_teams:
                continue
            template = template or blue
            for red_path, red in reds:
                if args.exclude_partners and path.resolve() == red_path.resolve():
                    continue  # its own training partner: left out
                key = f"{key_of(path)}|{key_of(red_path)}|{args.size}|{args.episodes}|{args.n_envs}|{args.seed}"
                if key not in cache:
                    cache[key] = head_to_head(blue, red, args.size, args.episodes, args.n_envs, args.seed)
                    if cache_path is not None:
                        cache_path.write_text(json.dumps(cache, indent=0))
                pairs.append({"group": name, "trained": trained, "blue_run": path.parent.name,
                              "red_run": red_path.parent.name, **cache[key]})
            print(f"played {name} {path.parent.name} against {len(reds)} reds", file=sys.stderr, flush=True)
    if template is None:
        raise SystemExit("no finished blue-learning run found in the --blue folders")
    for s in range(args.untrained_seeds):
        for red_path, red in reds:
            key = (f"untrained|{template.policy_class.__name__}|{template.policy_kwargs}|{s}|{key_of(red_path)}|"
                   f"{args.size}|{args.episodes}|{args.n_envs}|{args.seed}")
            if key not in cache:
                cache[key] = head_to_head(untrained(template, args.size, s), red, args.size, args.episodes,
                                          args.n_envs, args.seed)
                if cache_path is not None:
                    cache_path.write_text(json.dumps(cache, indent=0))
            pairs.append({"group": "untrained", "trained": "-", "blue_run": f"seed {s}",
                          "red_run": red_path.parent.name, **cache[key]})
    report(pairs, [r.parent.name for r, _ in reds], args, time.process_time() - started)
    if tmp is not None:
        tmp.cleanup()


def matrix(pairs: list[dict[str, Any]], group: str, trained: str, reds: list[str], key: str) -> np.ndarray:
    """``(n_blue_runs, n_red_runs)`` of ``key`` for one row (blue runs in the order met, reds in ``reds``' order;
    NaN for a pair not played)."""
    rows = [p for p in pairs if (p["group"], p["trained"]) == (group, trained)]
    blues = list(dict.fromkeys(p["blue_run"] for p in rows))
    value = {(p["blue_run"], p["red_run"]): p[key] for p in rows}
    return np.array([[value.get((b, r), np.nan) for r in reds] for b in blues], dtype=np.float64)


def report(pairs: list[dict[str, Any]], reds: list[str], args: argparse.Namespace, cpu_s: float) -> None:
    """Print the table; write it and the pairs where asked."""
    rows = list(dict.fromkeys((p["group"], p["trained"]) for p in pairs))
    scratch = next(((g, t) for g, t in rows if t == args.size), None)
    lines = [f"Blue's win rate head to head against red trained from scratch at {args.size} ({len(reds)} red runs): "
             f"IQM over blue x red seed pairs [95 % stratified-bootstrap interval, reds as strata], "
             f"{args.episodes} games per pair (seed {args.seed})"
             + ("; a blue run never plays its own run's red (partners left out)" if args.exclude_partners else "")
             + f"; {cpu_model()}", "",
             "| blue group | blue trained at | blue runs | blue win rate | red win rate (IQM) | "
             "P(blue run beats a from-scratch blue run) |", "|---|---|---|---|---|---|"]
    out_rows = []
    scratch_blue = None if scratch is None else matrix(pairs, *scratch, reds, "blue_win_rate")
    for group, trained in rows:
        blue = matrix(pairs, group, trained, reds, "blue_win_rate")
        red = matrix(pairs, group, trained, reds, "red_win_rate")
        masked = bool(np.isnan(blue).any() or (scratch_blue is not None and np.isnan(scratch_blue).any()))
        est = masked_iqm(blue) if np.isnan(blue).any() else pooled_iqm(blue)
        both = two_way_iqm(blue)
        poi = None
        if scratch_blue is not None and (group, trained) != scratch:
            poi = (masked_poi(blue, scratch_blue) if masked
                   else probability_of_improvement(blue, scratch_blue, reps=2000))
        red_iqm = float(iqm(red[~np.isnan(red)]))
        lines.append(f"| {group} | {trained} | {blue.shape[0]} | {format_estimate(est, 2)} | {red_iqm:.2f} | "
                     + ("-" if poi is None else format_estimate(poi, 2)) + " |")
        out_rows.append({"group": group, "trained": trained, "blue_runs": blue.shape[0], "red_runs": blue.shape[1],
                         "blue_win_rate": est.as_dict(), "blue_win_rate_two_way": both.as_dict(),
                         "red_win_rate_iqm": red_iqm, "poi_vs_from_scratch": None if poi is None else poi.as_dict(),
                         "pairs_played": int(np.count_nonzero(~np.isnan(blue))),
                         "blue_win_rate_by_red": dict(zip(reds, np.nanmean(blue, axis=0).round(4).tolist()))})
    text = "\n".join(lines)
    print(text)
    print(f"CPU {cpu_s:.0f} s for the pairs played now", file=sys.stderr)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "cross_play.json").write_text(json.dumps(
            {"size": args.size, "episodes": args.episodes, "n_envs": args.n_envs, "seed": args.seed,
             "reds": reds, "cpu": cpu_model(), "rows": out_rows, "pairs": pairs}, indent=1))
        (out / "cross_play.md").write_text(text + "\n")


if __name__ == "__main__":
    main()

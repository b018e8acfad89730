"""The study's evaluation: win rates, screen exits and collisions per team (``docs/design.md``, "Evaluation")."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .multi_team import MultiTeamMixin, env_config, n_obs_rows, take_rows
from .opponents import make_driver


def _stderr(values: np.ndarray) -> float:
    return float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def _team_policy(spec: Any, team: str, env: Any) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A callable ``(obs rows, drone index) -> actions`` for one team, from any opponent spec the
    algorithms accept (``"heuristic"``, ``"passive"``, a model, a model path, an ``act`` object) or a
    callable ``obs -> actions``."""
    if callable(spec) and not hasattr(spec, "act") and not hasattr(spec, "policy"):
        return lambda obs, drone: np.asarray(spec(obs), dtype=np.float32)
    config = env_config(env)
    if config is None:
        raise ValueError("evaluate_teams needs the env's game (env.config) to drive a team by spec")
    try:
        return make_driver(team, spec, config).act
    except ValueError as err:
        raise ValueError(f"cannot drive team {team!r} with {spec!r}: {err}") from err


def evaluate_teams(model_or_policies: Any, env: Any, n_episodes: int = 1000, deterministic: bool = True,
                   ) -> dict[str, dict[str, float]]:
    """Play ``n_episodes`` games and report the study's metrics per team.

    Args:
        model_or_policies: a trained model (its ``predict`` drives its learning teams and its opponent
            drives the others), or a dict ``{"blue": spec, "red": spec}`` where each spec is
            ``"heuristic"``, ``"passive"``, a model holding actors for that team, a saved model's path,
            an object with ``act(obs, drone)``, or a callable ``obs (N, D) -> actions (N, 3)``. Under
            ``VecNormalize`` these drivers read the unnormalised observations.
        env: a VecEnv of the game with ``team_layout`` (``make_defence_vec_env`` or ``from_supersuit``);
            its rows are routed to the teams by that layout, whatever it is.
        n_episodes: games to count. Each copy plays ``ceil(n_episodes / n_copies)`` games and the first
            ``n_episodes`` in (round, copy) order are kept, so short games are not over-represented.
        deterministic: use the model's deterministic actions.

    Raises:
        ValueError: if ``env`` has no ``team_layout``, ``n_episodes`` is not a positive int, or a spec
            cannot drive its team.

    Returns:
        ``{team: {"win_rate", "win_rate_se", "exit_rate", "exit_rate_se", "collisions_opponents",
        "collisions_opponents_se", "episode_length", "episode_length_se", "episodes"}}``; collisions
        are per drone per episode.
    """
    layout = getattr(env, "team_layout", None)
    if layout is None:
        raise ValueError("evaluate_teams needs a VecEnv with team_layout: use sb3_marl_gnn.make_defence_vec_env "
                         "or sb3_marl_gnn.vec.from_supersuit")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive int, got {n_episodes!r}")
    n_copies = layout.n_copies
    if isinstance(model_or_policies, dict):
        unknown = set(model_or_policies) - set(layout.teams)
        if unknown or set(model_or_policies) != set(layout.teams):
            raise ValueError(f"give one policy per team {list(layout.teams)}, got {sorted(model_or_policies)}")
        drivers = {t: _team_policy(s, t, env) for t, s in model_or_policies.items()}

        def act(obs: np.ndarray) -> np.ndarray:
            if hasattr(env, "get_original_obs"):  # VecNormalize: drivers read the raw game
                obs = env.get_original_obs()
            out = np.zeros((n_obs_rows(obs), 3), dtype=np.float32)
            for team in layout.teams:
                rows, drone = layout.team_rows(team)
                out[rows] = drivers[team](take_rows(obs, rows), drone)
            return out
    elif (isinstance(model_or_policies, MultiTeamMixin)
          and not model_or_policies._rows_layout(layout.n_rows)[0].same_rows(layout)):
        def act(obs: np.ndarray) -> np.ndarray:  # this env's layout, not the one predict would read
            return model_or_policies.predict_rows(obs, layout, deterministic=deterministic)[0]
    else:
        def act(obs: np.ndarray) -> np.ndarray:
            return model_or_policies.predict(obs, deterministic=deterministic)[0]

    per_copy = -(-n_episodes // n_copies)
    game_rows = layout.game_rows()  # a game ends for all its drones at once
    first = {team: rows[:, 0] for team, rows in layout.rows.items()}  # each team's record of a copy
    records: list[tuple[int, int, dict[str, dict[str, Any]]]] = []
    done_count = np.zeros(n_copies, dtype=np.int64)
    obs = env.reset()
    while done_count.min() < per_copy:
        obs, _, dones, infos = env.step(act(obs))
        for copy in np.flatnonzero(np.asarray(dones)[game_rows]).tolist():
            if done_count[copy] < per_copy:
                stats = {team: infos[int(rows[copy])]["episode_team"] for team, rows in first.items()}
                records.append((int(done_count[copy]), copy, stats))
            done_count[copy] += 1
    records.sort(key=lambda r: (r[0], r[1]))
    records = records[:n_episodes]
    result = {}
    for team in layout.teams:
        cols = {
            "win_rate": np.array([r[2][team]["win"] for r in records], dtype=np.float64),
            "exit_rate": np.array([r[2][team]["exit"] for r in records], dtype=np.float64),
            "collisions_opponents": np.array([r[2][team]["collisions_opponents"] for r in records]),
            "episode_length": np.array([r[2][team]["length"] for r in records], dtype=np.float64),
        }
        out: dict[str, float] = {"episodes": float(len(records))}
        for key, values in cols.items():
            out[key] = float(values.mean())
            out[f"{key}_se"] = _stderr(values)
        result[team] = out
    return result


def format_table(results: dict[str, dict[str, float]]) -> str:
    """A markdown table of :func:`evaluate_teams` results."""
    lines = ["| team | win rate | screen exits | collisions w/ opponents per drone | episode length |",
             "|---|---|---|---|---|"]
    for team, r in results.items():
        lines.append(
            f"| {team} | {r['win_rate']:.3f} ± {r['win_rate_se']:.3f} | {r['exit_rate']:.3f} ± {r['exit_rate_se']:.3f} "
            f"| {r['collisions_opponents']:.2f} ± {r['collisions_opponents_se']:.2f} "
            f"| {r['episode_length']:.1f} ± {r['episode_length_se']:.1f} |")
    return "\n".join(lines)

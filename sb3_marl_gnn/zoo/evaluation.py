"""The zoo's evaluation: each learning team against the other team's scripted policy (docs/zoo.md).

This is the number the before/after tables print, ``evaluations.npz`` stores and tuning maximises:
for a model whose only learning team plays the scripted opponent, the model as trained; for a model in
which both teams learn, each team in turn against the other's scripted policy.
"""

from __future__ import annotations

from typing import Any

from ..common.evaluation import evaluate_teams

TEAMS = ("blue", "red")


def learning_teams_of(model: Any) -> tuple[str, ...]:
    """The model's learning teams (its public ``learning_teams``; both teams when it has none)."""
    return tuple(getattr(model, "learning_teams", None) or TEAMS)


def evaluate_vs_scripted(model: Any, env: Any, n_episodes: int, opponent: Any = "heuristic",
                         ) -> dict[str, dict[str, dict[str, float]]]:
    """Play ``n_episodes`` games per learning team against the scripted opponent.

    Args:
        model: a trained model (``predict``; ``learning_teams``).
        env: an evaluation VecEnv of the same game (``team_layout``).
        n_episodes: games per learning team.
        opponent: the model's own opponent setting; when it is ``"heuristic"`` and one team learns, the
            model plays as it was trained (``evaluate_teams(model, env)``).

    Returns:
        ``{learning_team: evaluate_teams result (both teams' rows)}``.
    """
    teams = learning_teams_of(model)
    all_teams = tuple(env.team_layout.teams)
    if len(teams) == 1 and opponent == "heuristic":
        return {teams[0]: evaluate_teams(model, env, n_episodes=n_episodes)}
    out = {}
    for team in teams:
        specs = {t: (model if t == team else "heuristic") for t in all_teams}
        out[team] = evaluate_teams(specs, env, n_episodes=n_episodes)
    return out


def team_scores(results: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """``{team: that team's metrics}`` from :func:`evaluate_vs_scripted`'s result."""
    return {team: r[team] for team, r in results.items()}


def format_tables(results: dict[str, dict[str, dict[str, float]]], title: str) -> str:
    """Markdown tables of :func:`evaluate_vs_scripted`'s result, one per learning team."""
    from ..common.evaluation import format_table

    parts = []
    for team, r in results.items():
        others = [t for t in r if t != team]
        parts.append(f"{title}: {team} learning, against the scripted {' and '.join(others)}")
        parts.append(format_table(r))
    return "\n".join(parts)

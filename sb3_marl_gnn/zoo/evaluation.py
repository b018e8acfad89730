"""The zoo's evaluation: each learning team against the other team's scripted policy (docs/zoo.md).

This is the number the before/after tables print, ``evaluations.npz`` stores and tuning maximises:
for a model whose only learning team plays the scripted opponent, the model as trained; for a model in
which both teams learn, each team in turn against the other's scripted policy.

Under ``VecNormalize`` (the zoo's ``normalize`` key) the learning teams read the wrapper's normalised
rows and the scripted teams the raw game (``get_original_obs()``), exactly as in training
(:class:`RawOpponentPlayer`); the evaluation env's statistics are the training env's, frozen
(:func:`sync_normalization`). See docs/zoo.md, "normalize".
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_normalize

from ..common.evaluation import evaluate_teams
from ..common.multi_team import env_config, take_rows
from ..common.opponents import make_driver

TEAMS = ("blue", "red")


def learning_teams_of(model: Any) -> tuple[str, ...]:
    """The model's learning teams (its public ``learning_teams``; both teams when it has none)."""
    return tuple(getattr(model, "learning_teams", None) or TEAMS)


def sync_normalization(model: Any, eval_env: Any) -> None:
    """Give ``eval_env``'s ``VecNormalize`` the statistics of the model's training env (SB3's
    ``sync_envs_normalization`` idea, for wrapper chains of different depths).

    The evaluation wrapper stays frozen: built with ``training=False`` and ``norm_reward=False``, it only
    reads the copied ``obs_rms`` / ``ret_rms``. Nothing happens when ``eval_env`` is not normalised.

    Args:
        model: the model being trained (``get_vec_normalize_env()``).
        eval_env: the evaluation VecEnv.

    Raises:
        ValueError: if ``eval_env`` is normalised but the model's env is not.
    """
    target = unwrap_vec_normalize(eval_env)
    if target is None:
        return
    source = model.get_vec_normalize_env() if hasattr(model, "get_vec_normalize_env") else None
    if source is None:
        raise ValueError("the evaluation env is wrapped in VecNormalize but the model's training env is not: "
                         "there are no statistics to evaluate with")
    if source.norm_obs:
        target.obs_rms = copy.deepcopy(source.obs_rms)
    target.ret_rms = copy.deepcopy(source.ret_rms)


class RawOpponentPlayer:
    """A model's ``predict`` on ``VecNormalize``'d rows, with the scripted teams driven on the raw game.

    The model's learning teams act on the normalised observations they were trained on; the rows of
    the teams in ``opponents`` are then replaced by those drivers' actions on
    ``vec_normalize.get_original_obs()``, the unnormalised observations of the same step (as the
    algorithms' rollouts do with ``_last_original_obs``). Recovering raw observations with
    ``unnormalize_obs`` instead would be off wherever ``clip_obs`` clipped.

    Args:
        model: a trained model (``predict``).
        env: the ``VecNormalize``-wrapped VecEnv it plays (``team_layout``, the game's ``config``);
            ``predict`` must be given this env's latest observations.
        opponents: ``{team: spec}`` for the teams to drive (``"heuristic"``, ``"passive"``, a model, a
            model path: see :func:`~sb3_marl_gnn.common.opponents.make_driver`).

    Raises:
        ValueError: if ``env`` has no ``VecNormalize`` or no game, or a spec cannot drive its team.
    """

    def __init__(self, model: Any, env: Any, opponents: dict[str, Any]) -> None:
        vec_normalize = unwrap_vec_normalize(env)
        if vec_normalize is None:
            raise ValueError("RawOpponentPlayer is for an env wrapped in VecNormalize; without it use the model")
        config = env_config(env)
        if config is None:
            raise ValueError("RawOpponentPlayer needs the env's game (env.config) to drive the scripted teams")
        self.model, self.vec_normalize, self.layout = model, vec_normalize, env.team_layout
        self.drivers = {team: make_driver(team, spec, config) for team, spec in opponents.items()}
        # Rows are copy-major: row copy * n_agents + agent, so a team's rows list drone 0..k-1 per copy.
        self._drone = {team: np.tile(np.arange(rows.shape[1]), rows.shape[0])
                       for team, rows in self.layout.rows.items()}

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False,
                ) -> tuple[np.ndarray, None]:
        """Actions for the env's latest (normalised) rows.

        Args:
            observation: the env's latest observations ``(n_rows, D)`` (or goal-mode dict rows).
            state, episode_start: unused, as SB3.
            deterministic: passed to the model's ``predict``.

        Returns:
            ``(actions (n_rows, 3), None)``.
        """
        actions = np.array(self.model.predict(observation, deterministic=deterministic)[0], dtype=np.float32)
        raw = self.vec_normalize.get_original_obs()
        for team, driver in self.drivers.items():
            rows = self.layout.rows[team].reshape(-1)
            actions[rows] = driver.act(take_rows(raw, rows), self._drone[team])
        return actions, None


def play_as_trained(model: Any, env: Any) -> Any:
    """The model, or under ``VecNormalize`` a :class:`RawOpponentPlayer` driving its non-learning teams
    with its own ``opponent`` on the raw game (``enjoy``, ``record-video``)."""
    teams = learning_teams_of(model)
    others = [t for t in env.team_layout.teams if t not in teams]
    if not isinstance(unwrap_vec_normalize(env), VecNormalize) or not others:
        return model
    return RawOpponentPlayer(model, env, {t: getattr(model, "opponent", "heuristic") for t in others})


def evaluate_vs_scripted(model: Any, env: Any, n_episodes: int, opponent: Any = "heuristic",
                         ) -> dict[str, dict[str, dict[str, float]]]:
    """Play ``n_episodes`` games per learning team against the scripted opponent.

    Args:
        model: a trained model (``predict``; ``learning_teams``).
        env: an evaluation VecEnv of the same game (``team_layout``), possibly wrapped in ``VecNormalize``
            (then the scripted teams read the raw game, see :class:`RawOpponentPlayer`).
        n_episodes: games per learning team.
        opponent: the model's own opponent setting; when it is ``"heuristic"`` and one team learns, the
            model plays as it was trained (``evaluate_teams(model, env)``).

    Returns:
        ``{learning_team: evaluate_teams result (both teams' rows)}``.
    """
    teams = learning_teams_of(model)
    all_teams = tuple(env.team_layout.teams)
    if unwrap_vec_normalize(env) is not None:
        # The learning team on the normalised rows, every other team scripted on the raw game.
        return {team: evaluate_teams(RawOpponentPlayer(model, env, {t: "heuristic" for t in all_teams if t != team}),
                                     env, n_episodes=n_episodes) for team in teams}
    if len(teams) == 1 and opponent == "heuristic":
        return {teams[0]: evaluate_teams(model, env, n_episodes=n_episodes)}
    out = {}
    for team in teams:
        specs = {t: (model if t == team else "heuristic") for t in all_teams}
        out[team] = evaluate_teams(specs, env, n_episodes=n_episodes)
    return out


def format_tables(results: dict[str, dict[str, dict[str, float]]], title: str) -> str:
    """Markdown tables of :func:`evaluate_vs_scripted`'s result, one per learning team."""
    from ..common.evaluation import format_table

    parts = []
    for team, r in results.items():
        others = [t for t in r if t != team]
        parts.append(f"{title}: {team} learning, against the scripted {' and '.join(others)}")
        parts.append(format_table(r))
    return "\n".join(parts)

"""MADDPG (Lowe et al., 2017, https://arxiv.org/abs/1706.02275) for teams of drones, on SB3's
off-policy base: decentralised deterministic actors, one centralised (graph) Q critic per team.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, ClassVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update, safe_mean

from ..common.opponents import TeamDriver, make_driver
from ..common.persistence import SafeSaveMixin, load_state_dicts, plain_init_params
from ..common.policies import MultiTeamPolicy
from ..common.team_buffer import TeamReplayBuffer
from ..envs.config import DefenceConfig
from ..vec.layout import TeamLayout
from .policies import GnnCriticPolicy, MlpCriticPolicy


class MADDPG(SafeSaveMixin, OffPolicyAlgorithm):
    """Multi-Agent DDPG with centralised team critics (SPEC §3).

    A timestep is one VecEnv row step, i.e. one drone step, as everywhere in SB3 (``learn(100_000)``
    on a 3v3 env of 8 copies is about 2,100 env steps of each copy). A *team transition* is one copy's
    step seen by one team; the replay memory and the batch count team transitions.

    Args:
        policy: ``"GnnCriticPolicy"`` (GATv2 + GMT critic) or ``"MlpCriticPolicy"`` (feed-forward critic).
        env: a VecEnv of the game with ``team_layout`` (``make_defence_vec_env`` or ``from_supersuit``).
        learning_rate: Adam learning rate of actors and critics (5e-4), or a schedule.
        buffer_size: replay memory in team transitions (10,000).
        learning_starts: timesteps of uniformly random actions before learning starts.
        batch_size: team transitions per gradient step (128).
        tau: soft update coefficient of the target networks (0.01).
        gamma: discount factor (0.99).
        train_freq: train every ``train_freq`` VecEnv steps (an int, or ``(n, "step")``).
        gradient_steps: gradient steps per training round (-1: as many as VecEnv steps collected).
        max_grad_norm: gradient-norm clipping of actors and critics (1.0).
        exploration_std: initial std of the Gaussian exploration noise on every action value (1.0).
        exploration_decay: the std decays as ``exploration_std * exp(-exploration_decay * episodes)``,
            episodes counted per env copy (2e-4).
        learning_teams: the teams that learn, ``("blue", "red")`` by default.
        opponent: drives every team that does not learn: ``"heuristic"`` (the scripted policies),
            ``"passive"`` (a team that does nothing), a saved model's path, or a loaded model holding
            actors for that team.
        share_parameters: one actor per team (True) or one per drone (False).
        policy_kwargs: extra policy arguments (``net_arch``, ``critic_kwargs``, ...).
        stats_window_size: episodes averaged in the team statistics that are logged.
        tensorboard_log, verbose, seed, device: as in SB3.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "GnnCriticPolicy": GnnCriticPolicy,
        "MlpCriticPolicy": MlpCriticPolicy,
    }
    policy: MultiTeamPolicy
    replay_buffer: TeamReplayBuffer

    def __init__(
        self,
        policy: str | type[MultiTeamPolicy],
        env: GymEnv | None,
        learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 10_000,
        learning_starts: int = 1_000,
        batch_size: int = 128,
        tau: float = 0.01,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        max_grad_norm: float = 1.0,
        exploration_std: float = 1.0,
        exploration_decay: float = 2e-4,
        learning_teams: tuple[str, ...] | list[str] = ("blue", "red"),
        opponent: Any = "heuristic",
        share_parameters: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(policy, str) and policy not in self.policy_aliases:
            raise ValueError(f"unknown policy {policy!r}; {type(self).__name__} offers {sorted(self.policy_aliases)}")
        if env is not None and getattr(env, "team_layout", None) is None:
            raise ValueError(
                f"{type(self).__name__} needs a VecEnv that says which rows form which team (team_layout): build "
                "it with sb3_marl_gnn.make_defence_vec_env(...), or adapt a SuperSuit env with "
                "sb3_marl_gnn.vec.from_supersuit(...)")
        for name, value in (("buffer_size", buffer_size), ("batch_size", batch_size)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not 0 < tau <= 1 or not 0 <= gamma <= 1:
            raise ValueError(f"need 0 < tau <= 1 and 0 <= gamma <= 1, got tau={tau}, gamma={gamma}")
        if max_grad_norm <= 0 or exploration_std < 0 or exploration_decay < 0:
            raise ValueError("max_grad_norm must be > 0, exploration_std and exploration_decay >= 0")
        learning_teams = tuple(learning_teams)
        if not learning_teams or len(set(learning_teams)) != len(learning_teams):
            raise ValueError(f"learning_teams must name at least one team, each once, got {learning_teams}")
        self.learning_teams = learning_teams
        self.max_grad_norm = max_grad_norm
        self.exploration_std = exploration_std
        self.exploration_decay = exploration_decay
        self.share_parameters = share_parameters
        self.opponent = opponent
        self._init_params = plain_init_params({
            "buffer_size": buffer_size, "learning_starts": learning_starts, "batch_size": batch_size,
            "tau": tau, "gamma": gamma, "train_freq": train_freq, "gradient_steps": gradient_steps,
            "max_grad_norm": max_grad_norm, "exploration_std": exploration_std,
            "exploration_decay": exploration_decay, "learning_teams": learning_teams,
            "opponent": opponent if isinstance(opponent, str) else None, "share_parameters": share_parameters,
            "policy_kwargs": policy_kwargs, "stats_window_size": stats_window_size,
        })
        self._team_sizes: dict[str, int] = {}
        self._drivers: dict[str, TeamDriver] = {}
        super().__init__(
            policy, env, learning_rate, buffer_size=buffer_size, learning_starts=learning_starts,
            batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps,
            policy_kwargs=policy_kwargs, stats_window_size=stats_window_size, tensorboard_log=tensorboard_log,
            verbose=verbose, device=device, seed=seed, support_multi_env=True, sde_support=False,
            supported_action_spaces=(spaces.Box,),
        )
        if env is not None:
            self._team_sizes = dict(env.team_layout.team_sizes)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _check_teams(self) -> None:
        unknown = [t for t in self.learning_teams if t not in self._team_sizes]
        if unknown:
            raise ValueError(f"learning_teams {unknown} do not exist; the env's teams are {list(self._team_sizes)}")

    def _setup_model(self) -> None:
        self._check_teams()
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, self.lr_schedule, team_sizes=self._team_sizes,
            learning_teams=self.learning_teams, share_parameters=self.share_parameters, **self.policy_kwargs,
        ).to(self.device)
        self._convert_train_freq()
        self._team_stats = {t: deque(maxlen=self._stats_window_size) for t in self._team_sizes}
        self._last_losses: dict[str, float] = {}
        if self.env is not None:
            self._setup_env_parts(self.env)

    def _setup_env_parts(self, env: Any) -> None:
        """The replay buffer and opponent drivers, which depend on the env's copies and game."""
        layout: TeamLayout = env.team_layout
        if dict(layout.team_sizes) != self._team_sizes:
            raise ValueError(f"the model's teams are {self._team_sizes}, the env's {dict(layout.team_sizes)}")
        self._layout = layout
        buffer = getattr(self, "replay_buffer", None)
        if buffer is None or buffer.team_layout.n_copies != layout.n_copies:
            self.replay_buffer = TeamReplayBuffer(self.buffer_size, self.observation_space, self.action_space,
                                                  layout, device=self.device)
        config = getattr(env, "config", None)
        if not isinstance(config, DefenceConfig):
            config = env.get_attr("config", indices=[0])[0]
        self._config = config
        self._drivers = {}
        for team in layout.teams:
            if team not in self.learning_teams:
                if self.opponent is None:
                    raise ValueError(f"team {team!r} does not learn: pass opponent='heuristic' or a trained model")
                self._drivers[team] = make_driver(team, self.opponent, config, type(self))
        self._first_rows = {team: set(rows[:, 0].tolist()) for team, rows in layout.rows.items()}

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        if getattr(env, "team_layout", None) is None:
            raise ValueError("set_env needs a VecEnv with team_layout (make_defence_vec_env or from_supersuit)")
        if dict(env.team_layout.team_sizes) != self._team_sizes:
            raise ValueError(f"the model was built for teams {self._team_sizes}, the env has "
                             f"{dict(env.team_layout.team_sizes)}")
        super().set_env(env, force_reset)
        self._setup_env_parts(env)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", *self.policy.optimizer_names()], []

    # ------------------------------------------------------------------ acting
    @property
    def exploration_noise_std(self) -> float:
        """Current std of the exploration noise (decays with the episodes played per copy)."""
        n_agents = max(sum(self._team_sizes.values()), 1)
        return self.exploration_std * math.exp(-self.exploration_decay * self._episode_num / n_agents)

    def _joint_actions(self, obs: np.ndarray, original_obs: np.ndarray | None, explore: bool,
                       random: bool = False) -> np.ndarray:
        """Actions ``(n_rows, 3)``: learning teams from their actors (or uniform while warming up),
        the other teams from their drivers. Rows are whole games, copy-major."""
        n = len(obs)
        layout, row_drone = self._rows_layout(n)
        actions = np.zeros((n, self.action_space.shape[0]), dtype=np.float32)
        learn_rows = np.concatenate([layout.rows[t].reshape(-1) for t in self.learning_teams])
        if random:
            actions[learn_rows] = np.random.uniform(-1, 1, size=(len(learn_rows), actions.shape[1]))
        else:
            with th.no_grad():
                obs_t = th.as_tensor(obs, dtype=th.float32, device=self.device)
                actions[:] = self.policy._predict(obs_t).cpu().numpy()
            if explore:
                noise = np.random.normal(0.0, self.exploration_noise_std, size=(len(learn_rows), actions.shape[1]))
                actions[learn_rows] = np.clip(actions[learn_rows] + noise, -1.0, 1.0)
        raw = obs if original_obs is None else original_obs  # scripted drivers read unnormalised obs
        for team, driver in self._opponent_drivers().items():
            rows = layout.rows[team].reshape(-1)
            actions[rows] = driver.act(raw[rows], row_drone[rows])
        return actions

    def _rows_layout(self, n_rows: int) -> tuple[TeamLayout, np.ndarray]:
        """The copy-major layout of ``n_rows`` rows and each row's drone index within its team (cached)."""
        n_agents = sum(self._team_sizes.values())
        copies = n_rows // n_agents
        cache = self.__dict__.setdefault("_layout_cache", {})
        if copies not in cache:
            layout = TeamLayout.copy_major(copies, self._team_sizes)
            drone = np.tile(np.concatenate([np.arange(s) for s in self._team_sizes.values()]), copies)
            cache[copies] = (layout, drone)
        return cache[copies]

    def _opponent_drivers(self) -> dict[str, TeamDriver]:
        """Drivers of the teams that do not learn (built on first use when the model has no env)."""
        if not self._drivers and len(self.learning_teams) < len(self._team_sizes):
            config = DefenceConfig.from_kwargs(**{f"n_{t}": s for t, s in self._team_sizes.items()})
            self._drivers = {t: make_driver(t, self.opponent, config, type(self))
                             for t in self._team_sizes if t not in self.learning_teams}
        return self._drivers

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1,
                       ) -> tuple[np.ndarray, np.ndarray]:
        warmup = self.num_timesteps < learning_starts
        original = self._last_original_obs if self._vec_normalize_env is not None else None
        actions = self._joint_actions(self._last_obs, original, explore=True, random=warmup)
        return actions, actions  # the action space is already [-1, 1]: buffer and env actions agree

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[Any, None]:
        """Actions for all VecEnv rows ``(n_rows, D) -> (n_rows, 3)``, or for one PettingZoo observation
        dict ``{agent: obs} -> {agent: action}``. Teams that do not learn are driven by the opponent."""
        if isinstance(observation, dict):
            agents = [f"{t}_{i}" for t, size in self._team_sizes.items() for i in range(size)]
            missing = [a for a in agents if a not in observation]
            if missing:
                raise ValueError(f"predict needs an observation for every agent; missing {missing}")
            rows = np.stack([np.asarray(observation[a], dtype=np.float32) for a in agents])
            actions = self._predict_rows(rows, deterministic)
            return {a: actions[i] for i, a in enumerate(agents)}, None
        obs = np.asarray(observation, dtype=np.float32)
        n_agents = sum(self._team_sizes.values())
        if obs.ndim != 2 or obs.shape[0] % n_agents or obs.shape[1:] != self.observation_space.shape:
            raise ValueError(f"predict takes VecEnv rows of shape (k * {n_agents}, {self.observation_space.shape[0]}) "
                             f"or a PettingZoo observation dict, got shape {obs.shape}")
        return self._predict_rows(obs, deterministic), None

    def _predict_rows(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        self.policy.set_training_mode(False)
        return self._joint_actions(obs, None, explore=not deterministic)

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        self.policy.set_training_mode(True)
        lr = self.lr_schedule(self._current_progress_remaining)
        for team_policy in self.policy.teams.values():
            for opt in (team_policy.actor_optimizer, team_policy.critic_optimizer):
                for group in opt.param_groups:
                    group["lr"] = lr
        losses: dict[str, list[float]] = {f"{t}/{k}": [] for t in self.learning_teams for k in ("critic_loss",
                                                                                                 "actor_loss")}
        for _ in range(gradient_steps):
            samples = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            for team in self.learning_teams:
                critic_loss, actor_loss = self._train_team(team, samples[team])
                losses[f"{team}/critic_loss"].append(critic_loss)
                losses[f"{team}/actor_loss"].append(actor_loss)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/learning_rate", lr)
        self.logger.record("train/exploration_std", self.exploration_noise_std)
        for key, values in losses.items():
            self._last_losses[key] = float(np.mean(values))
            self.logger.record(f"train/{key}", self._last_losses[key])

    def _train_team(self, team: str, batch: Any) -> tuple[float, float]:
        """One critic and one actor update of ``team`` on a batch of its team transitions.

        Shapes: observations ``(B, n, D)``, actions ``(B, n, 3)``, rewards and dones ``(B, 1)``.
        """
        tp = self.policy.teams[team]
        obs, actions = batch.observations, batch.actions
        with th.no_grad():
            next_actions = tp.actors_target(batch.next_observations)
            target_q = batch.rewards + (1.0 - batch.dones) * self.gamma * tp.critic_target(
                batch.next_observations, next_actions)
        critic_loss = F.mse_loss(tp.critic(obs, actions), target_q)
        tp.critic_optimizer.zero_grad()
        critic_loss.backward()
        th.nn.utils.clip_grad_norm_(tp.critic.parameters(), self.max_grad_norm)
        tp.critic_optimizer.step()

        # Deterministic policy gradient: for drone i, only drone i's action comes from its actor; the
        # others are the replayed ones. All n variants go through the critic as one batch (n, B, ...).
        n = tp.n_drones
        own = tp.actors(obs)
        replace = th.eye(n, dtype=th.bool, device=obs.device)[:, None, :, None]  # (n, 1, n, 1)
        joint = th.where(replace, own.unsqueeze(0), actions.unsqueeze(0))
        critic_params = list(tp.critic.parameters())
        for p in critic_params:  # the actor step needs gradients w.r.t. the actions only
            p.requires_grad_(False)
        q = tp.critic(obs.unsqueeze(0).expand(n, *obs.shape), joint)
        for p in critic_params:
            p.requires_grad_(True)
        actor_loss = -q.mean(dim=(1, 2)).sum()
        tp.actor_optimizer.zero_grad()
        actor_loss.backward()
        th.nn.utils.clip_grad_norm_(tp.actors.parameters(), self.max_grad_norm)
        tp.actor_optimizer.step()

        polyak_update(tp.critic.parameters(), tp.critic_target.parameters(), self.tau)
        polyak_update(tp.actors.parameters(), tp.actors_target.parameters(), self.tau)
        return float(critic_loss.item()), float(actor_loss.item())

    # ------------------------------------------------------------------ logging
    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        if dones is None or not hasattr(self, "_first_rows"):
            return
        for row in np.flatnonzero(dones).tolist():
            stats = infos[row].get("episode_team")
            if stats is None:
                continue
            for team, firsts in self._first_rows.items():
                if row in firsts:  # one record per team and episode
                    self._team_stats[team].append(stats)

    def team_statistics(self) -> dict[str, dict[str, float]]:
        """Mean win rate, exit rate and collisions per drone of each team over recent episodes."""
        out = {}
        for team, records in self._team_stats.items():
            out[team] = {
                "win_rate": safe_mean([r["win"] for r in records]),
                "exit_rate": safe_mean([r["exit"] for r in records]),
                "collisions_opponents": safe_mean([r["collisions_opponents"] for r in records]),
                "episodes": float(len(records)),
            }
        return out

    def dump_logs(self) -> None:
        for team, stats in self.team_statistics().items():
            if stats["episodes"]:
                self.logger.record(f"{team}/win_rate", stats["win_rate"])
                self.logger.record(f"{team}/exit_rate", stats["exit_rate"])
                self.logger.record(f"{team}/collisions_opponents_per_drone", stats["collisions_opponents"])
        super().dump_logs()

    def learn(self, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 20,
              tb_log_name: str = "MADDPG", reset_num_timesteps: bool = True, progress_bar: bool = False,
              ) -> MADDPG:
        """Train for ``total_timesteps`` drone steps. ``log_interval`` counts finished games (env copies)."""
        n_agents = sum(self._team_sizes.values())
        return super().learn(total_timesteps=total_timesteps, callback=callback, log_interval=log_interval * n_agents,
                             tb_log_name=tb_log_name, reset_num_timesteps=reset_num_timesteps,
                             progress_bar=progress_bar)

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto",
                       allow_pickle: bool = False) -> None:
        """Load weights from a dict of state dicts (as ``get_parameters`` returns) or a model file (read
        safely: see :meth:`load`)."""
        if isinstance(load_path_or_dict, dict):
            params, where = load_path_or_dict, "the given parameters"
        else:
            from ..common.save_util import load_zip

            _, params, _ = load_zip(load_path_or_dict, allow_pickle=allow_pickle, device="cpu")
            where = str(load_path_or_dict)
        load_state_dicts(self, params, where, exact_match=exact_match)

    def save_replay_buffer(self, path: Any) -> None:
        """Save the team replay buffer (arrays + JSON metadata, no pickle)."""
        self.replay_buffer.save(path)

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """Load a team replay buffer saved by :meth:`save_replay_buffer` (must match the env's layout)."""
        layout = getattr(self, "_layout", None)
        self.replay_buffer = TeamReplayBuffer.load(path, device=self.device, team_layout=layout)

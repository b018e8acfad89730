"""MADDPG (Lowe et al., 2017, https://arxiv.org/abs/1706.02275) for teams of drones, on SB3's
off-policy base: decentralised deterministic actors, one centralised (graph) Q critic per team.

What is not MADDPG's (row layout, opponents, ``predict``, team statistics, ``set_env``, save / load)
comes from :class:`~sb3_marl_gnn.common.multi_team.MultiTeamMixin` (``docs/design.md``, "The multi-team
base"); this module keeps exploration, the replay buffer and the MADDPG update.
"""

from __future__ import annotations

import math
import pathlib
import warnings
from typing import Any, ClassVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update

from ..common.layout import TeamLayout
from ..common.multi_team import MultiTeamMixin, warn_dropped_buffer
from ..common.persistence import load_state_dicts, plain_init_params
from ..common.team_buffer import TeamReplayBuffer
from .policies import GnnCriticPolicy, MlpCriticPolicy, MultiTeamPolicy, map_obs


class MADDPG(MultiTeamMixin, OffPolicyAlgorithm):
    """Multi-Agent DDPG with centralised team critics (``docs/design.md``, "Algorithms").

    A timestep is one VecEnv row step, i.e. one drone step, as everywhere in SB3 (``learn(100_000)``
    on a 3v3 env of 8 copies is about 2,100 env steps of each copy). A *team transition* is one copy's
    step seen by one team; the replay memory and the batch count team transitions.

    Args:
        policy: ``"GnnCriticPolicy"`` (GATv2 + GMT critic) or ``"MlpCriticPolicy"`` (feed-forward critic).
        env: a VecEnv of the game with ``team_layout`` (``make_defence_vec_env`` or ``from_supersuit``).
        learning_rate: Adam learning rate of actors and critics (5e-4), or a schedule.
        buffer_size: replay memory in team transitions (10,000).
        replay_buffer_class: the replay buffer (default :class:`~sb3_marl_gnn.common.TeamReplayBuffer`).
            It is built as ``cls(buffer_size, observation_space, action_space, team_layout=layout,
            device=device, handle_timeout_termination=..., **replay_buffer_kwargs)``, plus ``env=<the
            VecEnv>`` when the class sets ``needs_env = True`` (as SB3 does for HER).
        replay_buffer_kwargs: extra arguments of the replay buffer.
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
            ``"passive"`` (a team that does nothing), a saved model's path (``str`` or ``pathlib.Path``,
            stored resolved), a loaded model holding actors for that team, or an object with
            ``act(obs, drone)``.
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
        replay_buffer_class: type[TeamReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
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
        for name, value in (("buffer_size", buffer_size), ("batch_size", batch_size)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not 0 < tau <= 1 or not 0 <= gamma <= 1:
            raise ValueError(f"need 0 < tau <= 1 and 0 <= gamma <= 1, got tau={tau}, gamma={gamma}")
        if max_grad_norm <= 0 or exploration_std < 0 or exploration_decay < 0:
            raise ValueError("max_grad_norm must be > 0, exploration_std and exploration_decay >= 0")
        if replay_buffer_class is not None and not (isinstance(replay_buffer_class, type)
                                                    and hasattr(replay_buffer_class, "sample")):
            raise TypeError(f"replay_buffer_class must be a replay buffer class, got {replay_buffer_class!r}")
        self._init_teams(env, learning_teams, opponent)
        self.max_grad_norm = max_grad_norm
        self.exploration_std = exploration_std
        self.exploration_decay = exploration_decay
        self.share_parameters = share_parameters
        self._init_params = plain_init_params({
            "buffer_size": buffer_size, "replay_buffer_class": replay_buffer_class,
            "replay_buffer_kwargs": replay_buffer_kwargs, "learning_starts": learning_starts, "batch_size": batch_size,
            "tau": tau, "gamma": gamma, "train_freq": train_freq, "gradient_steps": gradient_steps,
            "max_grad_norm": max_grad_norm, "exploration_std": exploration_std,
            "exploration_decay": exploration_decay, "learning_teams": self.learning_teams,
            "opponent": self.opponent if isinstance(self.opponent, str) else None, "share_parameters": share_parameters,
            "policy_kwargs": policy_kwargs, "stats_window_size": stats_window_size,
        })
        super().__init__(
            policy, env, learning_rate, buffer_size=buffer_size, replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs, learning_starts=learning_starts,
            batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps,
            policy_kwargs=policy_kwargs, stats_window_size=stats_window_size, tensorboard_log=tensorboard_log,
            verbose=verbose, device=device, seed=seed, support_multi_env=True, sde_support=False,
            supported_action_spaces=(spaces.Box,),
        )
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        """SB3's off-policy set-up (schedule, seed, policy, train frequency, replay buffer through
        ``replay_buffer_class``), with the buffer sized by the env's team layout."""
        self._check_teams()
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, self.lr_schedule, team_sizes=self._team_sizes,
            learning_teams=self.learning_teams, share_parameters=self.share_parameters, **self.policy_kwargs,
        ).to(self.device)
        self._convert_train_freq()
        self._setup_teams()
        self._last_losses: dict[str, float] = {}
        if self.env is not None:
            self._setup_env_parts(self.env)

    def _on_env_layout(self, layout: TeamLayout) -> None:
        """Build the replay buffer for ``layout`` (kept when the number of copies is unchanged)."""
        buffer = getattr(self, "replay_buffer", None)
        if buffer is not None and buffer.team_layout.n_copies == layout.n_copies:
            return
        if buffer is not None:
            warn_dropped_buffer(buffer.size() * buffer.n_envs)
        self.replay_buffer = self._make_replay_buffer(layout)

    def _make_replay_buffer(self, layout: TeamLayout) -> TeamReplayBuffer:
        """The replay buffer as SB3 builds it: ``replay_buffer_class`` and ``replay_buffer_kwargs``."""
        buffer_class = self.replay_buffer_class or TeamReplayBuffer
        kwargs = dict(self.replay_buffer_kwargs or {})
        kwargs.setdefault("handle_timeout_termination", True)
        if getattr(buffer_class, "needs_env", False) is True:
            kwargs["env"] = self.env
        return buffer_class(self.buffer_size, self.observation_space, self.action_space, team_layout=layout,
                            device=self.device, **kwargs)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", *self.policy.optimizer_names()], []

    # ------------------------------------------------------------------ acting
    @property
    def exploration_noise_std(self) -> float:
        """Current std of the exploration noise (decays with the episodes played per copy)."""
        n_agents = max(sum(self._team_sizes.values()), 1)
        return self.exploration_std * math.exp(-self.exploration_decay * self._episode_num / n_agents)

    def _learning_team_actions(self, obs: Any, explore: bool) -> np.ndarray:
        """The multi-team base's hook: deterministic actor actions, plus exploration noise if ``explore``.

        Args:
            obs: VecEnv rows ``(n_rows, D)`` (or a dict of such), whole games.
            explore: add the Gaussian exploration noise (std :attr:`exploration_noise_std`), clipped to
                ``[-1, 1]``, on the learning teams' rows.

        Returns:
            Actions ``(n_rows, action_dim)``.
        """
        with th.no_grad():
            actions = self.policy._predict(self.policy.obs_to_tensor_rows(obs)).cpu().numpy()
        if explore:
            learn_rows = self._learning_rows(len(actions))
            noise = np.random.normal(0.0, self.exploration_noise_std, size=(len(learn_rows), actions.shape[1]))
            actions[learn_rows] = np.clip(actions[learn_rows] + noise, -1.0, 1.0)
        return actions

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1,
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Training actions: uniform for the learning teams while warming up (``learning_starts``), then
        the actors with exploration noise; the drivers' actions for the other teams."""
        obs = self._last_obs
        if self.num_timesteps < learning_starts:
            n = len(obs["observation"]) if isinstance(obs, dict) else len(obs)
            actions = np.zeros((n, self.action_space.shape[0]), dtype=np.float32)
            learn_rows = self._learning_rows(n)
            actions[learn_rows] = np.random.uniform(-1, 1, size=(len(learn_rows), actions.shape[1]))
        else:
            actions = self._learning_team_actions(obs, explore=True)
        raw = self._last_original_obs if self._vec_normalize_env is not None else obs
        self._override_opponents(actions, raw)
        return actions, actions  # the action space is already [-1, 1]: buffer and env actions agree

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
            next_actions = tp.act(batch.next_observations, target=True)
            target_q = batch.rewards + (1.0 - batch.dones) * self.gamma * tp.q_value(
                batch.next_observations, next_actions, target=True)
        critic_loss = F.mse_loss(tp.q_value(obs, actions), target_q)
        tp.critic_optimizer.zero_grad()
        critic_loss.backward()
        th.nn.utils.clip_grad_norm_(tp.critic.parameters(), self.max_grad_norm)
        tp.critic_optimizer.step()

        # Deterministic policy gradient: for drone i, only drone i's action comes from its actor; the
        # others are the replayed ones. All n variants go through the critic as one batch (n, B, ...).
        n = tp.n_drones
        own = tp.act(obs)
        replace = th.eye(n, dtype=th.bool, device=actions.device)[:, None, :, None]  # (n, 1, n, 1)
        joint = th.where(replace, own.unsqueeze(0), actions.unsqueeze(0))
        critic_params = list(tp.critic.parameters())
        for p in critic_params:  # the actor step needs gradients w.r.t. the actions only
            p.requires_grad_(False)
        q = tp.q_value(map_obs(lambda x: x.unsqueeze(0).expand(n, *x.shape), obs), joint)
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

    # ------------------------------------------------------------------ learn, parameters, buffer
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
        """Save the team replay buffer (arrays + JSON metadata, no pickle).

        Args:
            path: the file; ``.npz`` is added when missing, so ``load_replay_buffer`` takes the same
                argument.
        """
        self.replay_buffer.save(path)

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """Load a replay buffer saved by :meth:`save_replay_buffer` (it must match the env's layout).

        Args:
            path: the path given to ``save_replay_buffer`` (with or without ``.npz``).
            truncate_last_traj: for a buffer with episodes (``truncate_last_trajectory``, as HER's),
                drop the unfinished last episode of each copy, as SB3 does; plain team buffers have none.

        Raises:
            FileNotFoundError: if neither ``path`` nor ``path.npz`` exists.
            ValueError: if the file is not a buffer of the model's layout.
        """
        path = pathlib.Path(path)
        if not path.exists() and path.with_name(path.name + ".npz").exists():
            path = path.with_name(path.name + ".npz")
        buffer_class = self.replay_buffer_class or TeamReplayBuffer
        self.replay_buffer = buffer_class.load(path, device=self.device, team_layout=getattr(self, "_layout", None))
        if hasattr(self.replay_buffer, "set_env") and getattr(buffer_class, "needs_env", False) is True:
            self.replay_buffer.set_env(self.env)
        if hasattr(self.replay_buffer, "truncate_last_trajectory"):
            if truncate_last_traj:
                self.replay_buffer.truncate_last_trajectory()
            else:
                warnings.warn("the last trajectory of each copy is unfinished in the loaded buffer; learn with "
                              "reset_num_timesteps=False and the env's state to continue it", stacklevel=2)

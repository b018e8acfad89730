"""MAPPO (Yu et al., 2022, https://arxiv.org/abs/2103.01955) for teams of drones, on SB3's ``PPO``:
decentralised Gaussian actors per drone, one centralised (graph) value per team (docs/mappo.md).

What is not MAPPO's (row layout, opponents, ``predict``, team statistics, ``set_env``, save / load)
comes from :class:`~sb3_marl_gnn.common.multi_team.MultiTeamMixin` (``docs/design.md``, "The multi-team
base"); this module keeps the team rollouts, the value normalisation and the PPO update.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule, explained_variance
from stable_baselines3.common.vec_env import VecEnv

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.common.buffers.rollout import TeamRolloutBuffer
from sb3_marl_gnn.common.io.persistence import plain_init_params
from sb3_marl_gnn.common.layout import TeamLayout
from sb3_marl_gnn.common.multi_team import MultiTeamMixin
from sb3_marl_gnn.common.optim import clip_grad_norms, means_in_one_sync
from sb3_marl_gnn.common.shared_args import MultiTeamKwargs, Unpack, shared_signature
from sb3_marl_gnn.common.threads import torch_threads
from sb3_marl_gnn.envs.core import ObservationLayout
from sb3_marl_gnn.envs.games import plays_defence
from sb3_marl_gnn.mappo.policies import GnnCriticPolicy, MAPPOPolicy, MlpCriticPolicy, rows_status
from sb3_marl_gnn.mappo.team_step import build_actor_critic_stacks, evaluate_teams_together
from sb3_marl_gnn.nn.teams import StackedNetwork
from sb3_marl_gnn.vec.env_ids import env_of

STATUS_IN_OWN = 4  # own features: position (2), velocity (2), status, comm state (envs/core.py)


class MAPPO(MultiTeamMixin, PPO):
    """Multi-Agent PPO with a centralised value per team (docs/design.md, "Algorithms").

    A timestep is one VecEnv row step (one drone step), as in SB3. A rollout is ``n_steps`` VecEnv
    steps of every copy; minibatches are drawn over (step, copy) pairs, each a whole team graph
    (:class:`~sb3_marl_gnn.common.buffers.rollout.TeamRolloutBuffer`).

    Losses per learning team (summed over teams, one Adam step per minibatch): the clipped surrogate
    over the team's *active* drones (death masking), minus ``ent_coef`` times their entropy, plus
    ``vf_coef`` times the clipped value loss ``max(l(V, R), l(V_old + clip(V - V_old, ±ε_v), R))`` with
    ``l`` Huber (δ = ``huber_delta``) or squared error, in normalised units when ``normalize_value``.

    Args:
        policy: ``"GnnCriticPolicy"`` (GATv2 + GMT value) or ``"MlpCriticPolicy"`` (MLP value).
        env: a VecEnv of the game with ``team_layout`` (``make_defence_vec_env`` or ``from_supersuit``).
        learning_rate: Adam learning rate of actors and values (5e-4, the study's), or a schedule.
        n_steps: VecEnv steps per copy per rollout (128).
        batch_size: (step, copy) pairs per minibatch; ``None`` (default): a quarter of the rollout, i.e.
            4 large minibatches (Yu et al.: large batches, few minibatches).
        n_epochs: passes over each rollout (5, docs/design.md "Algorithms").
        gamma: discount factor (0.99).
        gae_lambda: GAE λ (0.99, docs/design.md "Algorithms").
        clip_range: PPO's ratio clip ε (0.2), or a schedule.
        clip_range_vf: value clip ε_v (0.2; in normalised units when ``normalize_value``), ``None``
            for no value clipping.
        normalize_advantage: standardise each team's advantages per minibatch (True).
        normalize_value: learn values normalised by running statistics of the returns (True); the
            statistics are saved with the weights.
        value_loss: ``"huber"`` (the study's code, δ = ``huber_delta``) or ``"mse"``.
        huber_delta: Huber threshold (10).
        ent_coef: entropy bonus coefficient (0.01).
        vf_coef: value loss coefficient (1.0; actors and values share no parameters, so with Adam it
            mostly matters through gradient clipping).
        max_grad_norm: gradient-norm clip, applied to each team's actors and each team's value
            separately (10, Yu et al.).
        target_kl: stop an update's epochs when a team's approximate KL exceeds 1.5x this (None: off).
        death_masking: rows of disabled drones carry no policy gradient or entropy (True).
        rollout_buffer_class: the rollout buffer, as SB3's (default
            :class:`~sb3_marl_gnn.common.buffers.rollout.TeamRolloutBuffer`; a subclass of it), built as
            ``cls(n_steps, observation_space, action_space, team_layout, learning_teams, gamma=...,
            gae_lambda=..., device=..., **rollout_buffer_kwargs)``.
        rollout_buffer_kwargs: extra arguments of the rollout buffer.
        kwargs: the arguments every algorithm of the library takes (``learning_teams``, ``opponent``,
            ``share_parameters``, ``policy_kwargs`` (here also ``log_std_init``, ``value_norm_beta``, see
            :class:`~sb3_marl_gnn.mappo.policies.MAPPOPolicy`), ``stats_window_size``, ``tensorboard_log``,
            ``verbose``, ``seed``, ``device``, ``n_threads``), described in
            :class:`~sb3_marl_gnn.common.shared_args.MultiTeamKwargs`.

    Raises:
        ValueError: for an unknown policy, an env without ``team_layout``, a non-``Box`` action space,
            non-flat observations, ``n_steps * n_copies`` smaller than one minibatch, or bad numbers.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "GnnCriticPolicy": GnnCriticPolicy,
        "MlpCriticPolicy": MlpCriticPolicy,
    }
    #: Evaluate the learning teams' actors and critics in one batched pass per minibatch when they have one
    #: architecture (docs/design.md, "One step for all teams"). ``None`` (the default): on a CUDA device only
    #: (on a CPU it measured no faster, docs/benchmarks.md); ``True`` / ``False`` force it. Not saved.
    batch_teams: bool | None = None
    _stacks_cache: tuple[list[Any], tuple[StackedNetwork, StackedNetwork] | None] | None = None
    policy: MAPPOPolicy
    rollout_buffer: TeamRolloutBuffer
    # Saved as top-level schedule entries of the file (as learning_rate), not as init_params.
    _schedule_params: ClassVar[tuple[str, ...]] = ("clip_range", "clip_range_vf")

    @shared_signature
    def __init__(
        self,
        policy: str | type[MAPPOPolicy],
        env: GymEnv | None,
        learning_rate: float | Schedule = 5e-4,
        n_steps: int = 128,
        batch_size: int | None = None,
        n_epochs: int = 5,
        gamma: float = 0.99,
        gae_lambda: float = 0.99,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = 0.2,
        normalize_advantage: bool = True,
        normalize_value: bool = True,
        value_loss: str = "huber",
        huber_delta: float = 10.0,
        ent_coef: float = 0.01,
        vf_coef: float = 1.0,
        max_grad_norm: float = 10.0,
        target_kl: float | None = None,
        death_masking: bool = True,
        rollout_buffer_class: type[TeamRolloutBuffer] | None = None,
        rollout_buffer_kwargs: dict[str, Any] | None = None,
        **kwargs: Unpack[MultiTeamKwargs],
    ) -> None:
        env = env_of(env, type(self).__name__)  # an env id, as SB3 takes one
        policy, shared = self._init_multi_team(policy, env, dict(kwargs))
        if rollout_buffer_class is not None and not (isinstance(rollout_buffer_class, type)
                                                     and issubclass(rollout_buffer_class, TeamRolloutBuffer)):
            raise TypeError(f"rollout_buffer_class must be a subclass of TeamRolloutBuffer (MAPPO's buffer stores "
                            f"team rows), got {rollout_buffer_class!r}")
        if rollout_buffer_kwargs is not None and not isinstance(rollout_buffer_kwargs, dict):
            raise TypeError(f"rollout_buffer_kwargs must be a dict, got {type(rollout_buffer_kwargs).__name__}")
        if env is not None:
            if not isinstance(env.action_space, spaces.Box):
                raise ValueError(f"MAPPO needs a Box action space (continuous Gaussian actions), got "
                                 f"{env.action_space}; use the game's VecEnv (actions Box(-1, 1, (3,)))")
            if not isinstance(env.observation_space, spaces.Box) or len(env.observation_space.shape) != 1:
                raise ValueError(f"MAPPO needs flat Box observations, got {env.observation_space}; build the env "
                                 "with goal_conditioned=False")
        n_steps = check_int("n_steps", n_steps)
        n_epochs = check_int("n_epochs", n_epochs)
        if batch_size is not None:
            batch_size = check_int("batch_size", batch_size, minimum=2 if normalize_advantage else 1)
            # (load() builds without set-up and checks this when the env is attached: a loaded model may play
            # an env too small for its minibatch, and learn() refuses then)
            setting_up = kwargs.get("_init_setup_model", True)
            if env is not None and setting_up and n_steps * env.team_layout.n_copies < batch_size:
                pairs = n_steps * env.team_layout.n_copies
                raise ValueError(
                    f"n_steps * n_copies = {n_steps} * {env.team_layout.n_copies} = {pairs} (step, copy) pairs per "
                    f"rollout is smaller than one minibatch (batch_size={batch_size}); lower batch_size to at most "
                    f"{pairs}, raise n_steps, use more env copies, or pass batch_size=None")
        if value_loss not in ("huber", "mse"):
            raise ValueError(f"value_loss must be 'huber' or 'mse', got {value_loss!r}")
        # Written as ``not <valid range>``: NaN fails every comparison, so it is refused here instead of
        # reaching the first update. max_grad_norm=inf (no clipping) and target_kl=inf (never stop) are allowed.
        for name, value, ok, rule in (
                ("huber_delta", huber_delta, lambda x: 0 < x < np.inf, "a finite number > 0"),
                ("max_grad_norm", max_grad_norm, lambda x: x > 0, "a number > 0"),
                ("ent_coef", ent_coef, lambda x: 0 <= x < np.inf, "a finite number >= 0"),
                ("vf_coef", vf_coef, lambda x: 0 <= x < np.inf, "a finite number >= 0"),
                ("gamma", gamma, lambda x: 0 <= x <= 1, "a number in [0, 1]"),
                ("gae_lambda", gae_lambda, lambda x: 0 <= x <= 1, "a number in [0, 1]"),
                ("target_kl", target_kl, lambda x: x > 0, "None or a number > 0")):
            if value is None and name == "target_kl":
                continue
            number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if not number or not ok(value):
                raise ValueError(f"{name} must be {rule}, got {value!r}")
        for name, value in (("clip_range", clip_range), ("clip_range_vf", clip_range_vf)):
            if isinstance(value, (int, float)) and not 0 < value < np.inf:
                raise ValueError(f"{name} must be a finite number > 0 or a schedule (pass clip_range_vf=None for no "
                                 f"value clipping), got {value}")
        self.normalize_value = normalize_value
        self.value_loss = value_loss
        self.huber_delta = float(huber_delta)
        self.death_masking = death_masking
        self._init_params = plain_init_params({
            "n_steps": n_steps, "batch_size": batch_size, "n_epochs": n_epochs, "gamma": gamma,
            "gae_lambda": gae_lambda, "normalize_advantage": normalize_advantage, "normalize_value": normalize_value,
            "value_loss": value_loss, "huber_delta": huber_delta, "ent_coef": ent_coef, "vf_coef": vf_coef,
            "max_grad_norm": max_grad_norm, "target_kl": target_kl, "death_masking": death_masking,
            "rollout_buffer_class": rollout_buffer_class, "rollout_buffer_kwargs": rollout_buffer_kwargs,
            **self._shared_init_params(shared),
        })
        rows = env.num_envs * n_steps if env is not None else 2
        with warnings.catch_warnings():
            # PPO checks its batch size against rows; MAPPO's batches count (step, copy) pairs (checked above).
            warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
            super().__init__(
                policy, env, learning_rate=learning_rate, n_steps=n_steps, batch_size=rows, n_epochs=n_epochs,
                gamma=gamma, gae_lambda=gae_lambda, clip_range=clip_range, clip_range_vf=clip_range_vf,
                normalize_advantage=normalize_advantage, ent_coef=ent_coef, vf_coef=vf_coef,
                max_grad_norm=max_grad_norm, target_kl=target_kl, rollout_buffer_class=rollout_buffer_class,
                rollout_buffer_kwargs=rollout_buffer_kwargs, _init_setup_model=False, **self._sb3_args(shared),
            )
        self.batch_size = batch_size
        if shared["_init_setup_model"]:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _policy_extra_kwargs(self) -> dict[str, Any]:
        """The multi-team base's set-up hook: the value normalisation of the team policy."""
        return {"normalize_value": self.normalize_value}

    def _setup_algorithm(self) -> None:
        """The multi-team base's set-up hook: PPO's clip schedules (the rollout buffer is sized by the env's
        team layout, :meth:`_on_env_layout`)."""
        if not isinstance(self.clip_range, FloatSchedule):
            self.clip_range = FloatSchedule(self.clip_range)
        if self.clip_range_vf is not None and not isinstance(self.clip_range_vf, FloatSchedule):
            self.clip_range_vf = FloatSchedule(self.clip_range_vf)
        self._last_saturation: dict[str, float] = {}  # per team, on the latest rollout (as MADDPG)

    def _on_env_layout(self, layout: TeamLayout) -> None:
        """The multi-team base's hook: the rollout buffer, sized by the env's copies (rebuilt by ``set_env``).

        Raises:
            ValueError: if ``n_steps * n_copies`` is smaller than one minibatch.
        """
        # Death masking reads the defence game's status entry; another game's agents are always active.
        self._status_index: int | None = None
        if plays_defence(self._team_sizes, self._config):
            game = self._game()
            lay = ObservationLayout(game.n_landmarks, max(game.n_blue, game.n_red))
            self._status_index = lay.own.start + STATUS_IN_OWN
        buffer_class = self.rollout_buffer_class or TeamRolloutBuffer  # SB3's rollout_buffer_class / _kwargs
        self.rollout_buffer = buffer_class(
            self.n_steps, self.observation_space, self.action_space, layout, self.policy.learning_teams,
            gamma=self.gamma, gae_lambda=self.gae_lambda, device=self.device, **(self.rollout_buffer_kwargs or {}))
        pairs = self.n_steps * layout.n_copies
        self._minibatch_problem = None
        if self.batch_size is not None and pairs < self.batch_size:
            problem = (f"n_steps * n_copies = {pairs} is smaller than one minibatch (batch_size={self.batch_size}); "
                       "lower batch_size, raise n_steps or use more env copies")
            if not self.__dict__.get("_loading"):
                raise ValueError(problem)
            self._minibatch_problem = problem  # a model loaded onto a small env may play it; learn() refuses
        self._minibatch = self.batch_size if self.batch_size is not None else max(pairs // 4, 1)
        self._team_order = self.rollout_buffer.order  # (C, n) rows of the learning teams' drones

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    # ------------------------------------------------------------------ acting
    def _learning_team_actions(self, obs: Any, explore: bool, layout: TeamLayout | None = None) -> np.ndarray:
        """The multi-team base's hook: the learning teams' Gaussian actions, clipped into the action box.

        Args:
            obs: VecEnv rows ``(n_rows, D)``, whole games.
            explore: sample from the Gaussians; ``False`` gives the clipped means.
            layout: the rows' team layout (``None``: the env's, see ``_rows_layout``).

        Returns:
            Actions ``(n_rows, action_dim)`` (zeros on the rows of teams that do not learn).
        """
        return self._policy_row_actions(obs, not explore, layout)

    def _raw_obs(self) -> np.ndarray:
        """The unnormalised observation (scripted drivers and death masking read raw values)."""
        if self._vec_normalize_env is not None:
            return self._vec_normalize_env.get_original_obs()
        return self._last_obs

    def _truncation_values(self, new_obs: np.ndarray, copy_dones: np.ndarray, infos: list[dict[str, Any]],
                           ) -> np.ndarray | None:
        """``γ V(terminal observation)`` ``(C, K)`` for copies whose episode hit a time limit (as SB3 does),
        or ``None`` when none did. Reads the info dicts of ended copies only."""
        buf = self.rollout_buffer
        first = buf.order[:, 0]
        ended = np.flatnonzero(copy_dones)
        truncated = [c for c in ended.tolist() if infos[first[c]].get("TimeLimit.truncated", False)]
        if not truncated:
            return None
        rows = buf.order[truncated].reshape(-1)
        terminal = new_obs[rows].copy()
        for i, row in enumerate(rows.tolist()):
            if infos[row].get("terminal_observation") is not None:
                terminal[i] = infos[row]["terminal_observation"]
        if self._vec_normalize_env is not None:
            terminal = self._vec_normalize_env.normalize_obs(terminal)
        with th.no_grad():
            grouped = th.as_tensor(terminal.reshape(len(truncated), buf.n_drones, -1), device=self.device)
            values = self.policy.predict_values(grouped).cpu().numpy()
        out = np.zeros((buf.n_copies, buf.n_teams), dtype=np.float32)
        out[truncated] = self.gamma * values
        return out

    def _batched_values(self, grouped: np.ndarray, chunk: int = 8192) -> np.ndarray:
        """Team values in reward units ``(N, K)`` of grouped observations ``(N, n, D)``, in chunks."""
        out = np.empty((len(grouped), self.rollout_buffer.n_teams), dtype=np.float32)
        with th.no_grad():
            for start in range(0, len(grouped), chunk):
                obs = th.as_tensor(grouped[start:start + chunk], device=self.device)
                out[start:start + chunk] = self.policy.predict_values(obs).cpu().numpy()
        return out

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, rollout_buffer: TeamRolloutBuffer,
                         n_rollout_steps: int) -> bool:
        """Fill the team rollout buffer with ``n_rollout_steps`` VecEnv steps (SB3's loop, per team)."""
        if self._last_obs is None:
            raise ValueError("no previous observation: call learn() (it resets the env) rather than this method")
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()
        buf = rollout_buffer
        n_steps = 0
        while n_steps < n_rollout_steps:
            raw = self._raw_obs()
            obs_g = buf.group(self._last_obs)
            with th.no_grad():  # values come after the loop, for all steps at once
                actions_t, log_probs_t = self.policy.sample_actions(th.as_tensor(obs_g, device=self.device))
            actions = actions_t.cpu().numpy()
            env_actions = np.zeros((env.num_envs, self.action_space.shape[0]), dtype=np.float32)
            env_actions[self._team_order] = np.clip(actions, self.action_space.low, self.action_space.high)
            self._override_opponents(env_actions, raw)
            active = (rows_status(buf.group(raw), self._status_index) if self._status_index is not None
                      else np.ones(self._team_order.shape, dtype=bool))

            new_obs, rewards, dones, infos = env.step(env_actions)
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            # SB3 counts episodes only off-policy; count done rows as it does there (the logger and
            # learning curves turn rows into games), so time/episodes means the same for every algorithm.
            self._episode_num += int(np.count_nonzero(dones))
            n_steps += 1

            team_rewards = buf.team_rewards(rewards)
            copy_dones = buf.copy_flags(dones)
            if copy_dones.any():
                bootstrap = self._truncation_values(new_obs, copy_dones, infos)
                if bootstrap is not None:
                    team_rewards = team_rewards + bootstrap
            buf.add(obs_g, actions, log_probs_t.cpu().numpy(), active, team_rewards,
                    buf.copy_flags(self._last_episode_starts))
            self._last_obs = new_obs
            self._last_episode_starts = dones

        # The policy does not change during a rollout, so V(x_t) of every step can be computed after it,
        # as one batched pass: a graph critic costs about as much for a few graphs as for thousands,
        # so this is far cheaper than one pass per step (docs/mappo.md §4).
        buf.set_values(self._batched_values(buf.observations.reshape(-1, buf.n_drones, buf.obs_dim)
                                            ).reshape(buf.buffer_size, buf.n_copies, buf.n_teams))
        last_values = self._batched_values(buf.group(new_obs))
        buf.compute_returns_and_advantage(last_values, buf.copy_flags(dones))
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    # ------------------------------------------------------------------ training
    def _value_error(self, pred: th.Tensor, target: th.Tensor) -> th.Tensor:
        if self.value_loss == "huber":
            return F.huber_loss(pred, target, reduction="none", delta=self.huber_delta)
        return (pred - target) ** 2

    def train(self) -> None:
        """``n_epochs`` passes of minibatch updates over the rollout, every learning team at once."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        clip_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)
        buf = self.rollout_buffer
        teams = list(buf.team_slices.items())
        team_active = buf.team_active()
        # The value statistics are updated once per rollout, before the epochs. The value clip limits how
        # far the network's *output* moves, so the old outputs are recovered with the statistics the
        # rollout was collected under (as Yu et al.'s code, which stores the outputs), while the
        # targets use the updated ones (docs/mappo.md §3).
        old_stats: dict[str, tuple[th.Tensor, th.Tensor]] = {}
        for k, (team, _) in enumerate(teams):
            value_norm = self.policy.teams[team].value_norm
            if value_norm is not None:
                old_stats[team] = tuple(x.clone() for x in value_norm.mean_std())
                value_norm.update(th.as_tensor(buf.returns[..., k][team_active[..., k]], device=self.device))
        groups = self.policy.parameter_groups()
        logs: dict[str, list[th.Tensor]] = {}

        def log(key: str, value: th.Tensor) -> None:
            logs.setdefault(key, []).append(value.detach())

        continue_training = True
        stacks = self._team_stacks()
        for epoch in range(self.n_epochs):
            for batch in buf.get(self._minibatch):
                loss = th.zeros((), device=self.device)
                kls = []
                # Every team's networks in one batched pass where they can run as one (docs/design.md, "One
                # step for all teams"); the losses below stay per team, on each team's own rows.
                evaluated = (evaluate_teams_together(stacks, batch.observations, batch.actions,
                                                     [sl for _, sl in teams]) if stacks is not None else None)
                for k, (team, sl) in enumerate(teams):
                    tp = self.policy.teams[team]
                    if evaluated is not None:
                        values, log_prob, entropy = evaluated[k]
                    else:
                        values, log_prob, entropy = self.policy.evaluate_actions(
                            team, batch.observations[:, sl], batch.actions[:, sl])
                    mask = batch.active[:, sl] if self.death_masking else th.ones_like(log_prob)
                    n_active = mask.sum().clamp(min=1.0)
                    adv = batch.advantages[:, k]
                    if self.normalize_advantage and len(adv) > 1:
                        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    log_ratio = log_prob - batch.old_log_prob[:, sl]
                    ratio = log_ratio.exp()
                    surrogate = th.min(adv[:, None] * ratio, adv[:, None] * ratio.clamp(1 - clip_range, 1 + clip_range))
                    policy_loss = -(surrogate * mask).sum() / n_active
                    entropy_mean = (entropy * mask).sum() / n_active

                    returns, old_values = batch.returns[:, k], batch.old_values[:, k]
                    if tp.value_norm is not None:
                        old_mean, old_std = old_stats[team]
                        returns, old_values = tp.value_norm.normalize(returns), (old_values - old_mean) / old_std
                    error = self._value_error(values, returns)
                    if clip_vf is not None:
                        clipped = old_values + (values - old_values).clamp(-clip_vf, clip_vf)
                        error = th.max(error, self._value_error(clipped, returns))
                    vmask = batch.team_active[:, k]
                    value_loss = (error * vmask).sum() / vmask.sum().clamp(min=1.0)
                    loss = loss + policy_loss - self.ent_coef * entropy_mean + self.vf_coef * value_loss

                    with th.no_grad():
                        kl = ((ratio - 1 - log_ratio) * mask).sum() / n_active
                        clip_fraction = (((ratio - 1).abs() > clip_range).float() * mask).sum() / n_active
                    kls.append(kl)
                    log(f"{team}/policy_gradient_loss", policy_loss)
                    log(f"{team}/value_loss", value_loss)
                    log(f"{team}/entropy_loss", -entropy_mean)
                    log(f"{team}/approx_kl", kl)
                    log(f"{team}/clip_fraction", clip_fraction)
                if self.target_kl is not None and max(float(kl) for kl in kls) > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 2:  # at 1 the progress line is the only output
                        print(f"Early stopping at epoch {epoch}: a team's approximate KL passed 1.5 x target_kl")
                    break
                self.policy.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                for params in groups.values():
                    clip_grad_norms(params, self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break

        # Every logged value is read back from the device in one sync (on a GPU each read waits for the
        # device): the per-minibatch losses, SB3's PPO keys (the value loss averaged over
        # minibatches and teams, the last minibatch's loss), each team's action std and saturation.
        groups: dict[Any, list[Any]] = {("loss", key): values for key, values in logs.items()}
        value_losses = [v for team, _ in teams for v in logs.get(f"{team}/value_loss", [])]
        if value_losses:
            groups[("sb3", "value_loss")] = value_losses
            groups[("sb3", "loss")] = [loss.detach()]
        for team, _ in teams:
            groups[("std", team)] = [self.policy.teams[team].actors.std().detach().mean()]
        for team, share in self._saturation(teams).items():
            groups[("saturation", team)] = [share]
        means = means_in_one_sync(groups)
        for (kind, key), value in means.items():
            if kind == "loss":
                self._last_losses[key] = value
                self.logger.record(f"train/{key}", value)
            elif kind == "sb3":
                self.logger.record(f"train/{key}", value)
            elif kind == "std":
                self.logger.record(f"train/{key}/std", value)
            else:
                self._last_saturation[key] = value
                self.logger.record(f"train/{key}/action_saturation", value)
        for k, (team, _) in enumerate(teams):  # numpy arrays of the rollout buffer: no device read
            ev = float(explained_variance(buf.values[..., k].reshape(-1), buf.returns[..., k].reshape(-1)))
            self._last_losses[f"{team}/explained_variance"] = ev
            self.logger.record(f"train/{team}/explained_variance", ev)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_vf is not None:
            self.logger.record("train/clip_range_vf", clip_vf)

    def _team_stacks(self) -> tuple[StackedNetwork, StackedNetwork] | None:
        """The learning teams' actors and critics stacked for one batched evaluation per minibatch, or ``None``:
        one evaluation per team (``batch_teams`` off, one learning team, teams of other shapes, or a policy
        that overrides ``evaluate_actions``)."""
        batch = self.device.type == "cuda" if self.batch_teams is None else bool(self.batch_teams)
        if not batch or type(self.policy).evaluate_actions is not MAPPOPolicy.evaluate_actions:
            return None
        tps = [self.policy.teams[t] for t in self.policy.team_slices]
        cached = self._stacks_cache
        if cached is None or len(cached[0]) != len(tps) or any(a is not b for a, b in zip(cached[0], tps)):
            self._stacks_cache = cached = (tps, build_actor_critic_stacks(tps))
        return cached[1]

    def _saturation(self, teams: list[tuple[str, slice]], max_graphs: int = 4096) -> dict[str, th.Tensor]:
        """Per team, the share of the deterministic actions' values (the Gaussian means, clipped to the
        action box as the env clips them) beyond ±0.99, on up to ``max_graphs`` of the rollout's team
        observations after the update (0-dim tensors, logged as ``train/<team>/action_saturation``). The
        collapse signal MADDPG logs too (docs/learning.md); no random numbers are drawn."""
        buf = self.rollout_buffer
        grouped = buf.observations.reshape(-1, buf.n_drones, buf.obs_dim)[:max_graphs]
        with th.no_grad():
            means, _ = self.policy.sample_actions(th.as_tensor(grouped, device=self.device), deterministic=True)
        return {team: (means[:, sl].clamp(-1.0, 1.0).abs() > 0.99).float().mean() for team, sl in teams}

    # ------------------------------------------------------------------ learn
    def learn(self, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 1,
              tb_log_name: str = "MAPPO", reset_num_timesteps: bool = True, progress_bar: bool = False,
              ) -> MAPPO:
        """Train for ``total_timesteps`` drone steps; ``log_interval`` counts rollouts (as PPO)."""
        if self.env is None:
            raise ValueError("this model has no env: pass env= to MAPPO(...) / MAPPO.load(...), or call set_env")
        if self.__dict__.get("_minibatch_problem"):
            raise ValueError(self._minibatch_problem)
        with torch_threads(self.n_threads):  # docs/design.md, "Threads"
            return super().learn(total_timesteps=total_timesteps, callback=callback, log_interval=log_interval,
                                 tb_log_name=tb_log_name, reset_num_timesteps=reset_num_timesteps,
                                 progress_bar=progress_bar)

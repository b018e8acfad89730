"""MADDPG (Lowe et al., 2017, https://arxiv.org/abs/1706.02275) for teams of drones, on SB3's
off-policy base: decentralised deterministic actors, one centralised (graph) Q critic per team.

What is not MADDPG's (row layout, opponents, ``predict``, team statistics, ``set_env``, save / load)
comes from :class:`~sb3_marl_gnn.common.multi_team.MultiTeamMixin` (``docs/design.md``, "The multi-team
base"); this module keeps exploration, the replay buffer and the MADDPG update.
"""

from __future__ import annotations

import contextlib
import math
import pathlib
import warnings
from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, Schedule

from sb3_marl_gnn.checks import is_int, is_number
from sb3_marl_gnn.common.buffers.replay import TeamReplayBuffer, check_n_steps
from sb3_marl_gnn.common.io.persistence import plain_init_params
from sb3_marl_gnn.common.layout import TeamLayout
from sb3_marl_gnn.common.multi_team import MultiTeamMixin, warn_dropped_buffer
from sb3_marl_gnn.common.optim import clip_grad_norms, means_in_one_sync, polyak_update_all
from sb3_marl_gnn.common.shared_args import MultiTeamKwargs, Unpack, shared_signature
from sb3_marl_gnn.common.threads import torch_threads
from sb3_marl_gnn.envs.games import plays_defence
from sb3_marl_gnn.maddpg.policies import GnnCriticPolicy, MlpCriticPolicy, MultiTeamPolicy
from sb3_marl_gnn.maddpg.team_step import build_stacks, train_teams_together
from sb3_marl_gnn.nn.teams import StackedNetwork
from sb3_marl_gnn.vec.env_ids import env_of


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
        gradient_steps: gradient steps per training round (1: one per VecEnv step, SB3's default), or
            -1: ``updates_per_game_step`` gradient steps per game copy stepped in the round, i.e. per team
            transition collected (the study's ratio with the default ``updates_per_game_step=1.0``;
            SB3's -1 would count VecEnv rows, i.e. drones). See ``docs/maddpg.md``, "Update ratio".
        n_steps: 1 (the study's one-step TD targets), or ``k > 1``: k-step returns, as SB3's
            ``n_steps`` (its ``NStepReplayBuffer``): the critic's target sums the team's rewards of up
            to ``k`` steps of the same copy, discounted, stopping at the episode's end, and bootstraps
            from the observation after them with ``gamma ** steps``. With MADDPGv2's HER buffer a
            relabelled sample sums the rewards its new goal earns over the same steps.
        max_grad_norm: gradient-norm clipping of actors and critics (1.0).
        exploration_std: initial std of the Gaussian exploration noise (1.0): one float for every action
            value, or a ``(force, comm)`` pair, one std for the force actions and one for the comm action
            (the last action value); the study's is ``(1.0, 0.5)``.
        exploration_decay: the std (both of a pair) decays as ``exploration_std * exp(-exploration_decay *
            episodes)``, episodes counted per env copy (2e-4).
        updates_per_game_step: with ``gradient_steps=-1``, gradient steps per game copy stepped (1.0, the
            study's ratio); fractions are allowed (0.25: one gradient step per four game steps, the
            remainder carried over to the next round). Must stay 1.0 when ``gradient_steps >= 0``.
        actor_reg: weight of the penalty ``mean(pre_tanh ** 2)`` on the actors' pre-activation outputs
            added to the actor loss (0: off; Lowe et al.'s reference code uses 1e-3). Guards against
            actors saturating at +-1.
        target_policy_noise: std of TD3's target policy smoothing: Gaussian noise, clipped to
            ``+-target_noise_clip``, added to the target actors' actions in the critic target, which are
            then clipped to ``[-1, 1]`` (0: off, the study's MADDPG).
        target_noise_clip: the clip of that noise (0.5, TD3's); must be > 0.
        policy_delay: TD3's delayed policy update: the actors and every target network are updated once
            per ``policy_delay`` critic updates (1: every update, MADDPG's; TD3 uses 2).
        action_noise: an SB3 :class:`~stable_baselines3.common.noise.ActionNoise` (``NormalActionNoise``,
            ``OrnsteinUhlenbeckActionNoise``, ...) added to the learning teams' actions instead of the
            ``exploration_std`` Gaussian (which is then unused), clipped to ``[-1, 1]``. SB3 vectorises it
            over the VecEnv rows and resets a row's noise when its episode ends. It is not saved in the
            model file (pass it to ``load`` again).
        optimize_memory_usage: SB3's option without a multi-team counterpart: only ``False`` (as ``use_sde``).
        actor_gradient: ``"per_drone"`` (Lowe et al.: the policy gradient of drone ``i`` replaces only its
            own action by its actor's, the others are replayed; ``n`` critic calls, batched) or ``"joint"``
            (every drone's action from the current actors in one critic call, FACMAC's centralised
            gradient; ``n`` times less critic work).
        critic_dtype: ``"float32"`` or ``"bfloat16"``: run the critic forward passes (and so their
            backward passes) under ``torch.autocast`` in bfloat16 on the model's device (CPU or CUDA).
            Weights, optimiser states, losses and actors stay float32.
        kwargs: the arguments every algorithm of the library takes (``learning_teams``, ``opponent``,
            ``share_parameters``, ``policy_kwargs``, ``stats_window_size``, ``tensorboard_log``, ``verbose``,
            ``seed``, ``device``, ``n_threads``), described in
            :class:`~sb3_marl_gnn.common.shared_args.MultiTeamKwargs`.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "GnnCriticPolicy": GnnCriticPolicy,
        "MlpCriticPolicy": MlpCriticPolicy,
    }
    policy: MultiTeamPolicy
    replay_buffer: TeamReplayBuffer
    #: Train the learning teams in one batched step when their networks have one architecture (docs/design.md,
    #: "One step for all teams"; the same maths as one step per team, to float32 rounding). ``None`` (the
    #: default): on a CUDA device only, where a step's cost is its kernel launches; on a CPU the batched step
    #: measured no faster (docs/benchmarks.md, "The training step against the per-team reference"), so the
    #: per-team step, bit for bit today's numbers, stays. ``True`` / ``False`` (on the class or a model) force
    #: it on or off; it is a setting of the process, not saved with the model.
    batch_teams: bool | None = None
    _stacks_cache: tuple[list[Any], dict[str, StackedNetwork] | None] | None = None
    #: The batched step's network dtype: ``None`` (float32), or ``torch.bfloat16`` for low-precision weights on
    #: float32 master copies. Measured by ``benchmarks/train_step.py`` and not an option (docs/benchmarks.md:
    #: below the 1.5x that would make it one).
    _stack_dtype: th.dtype | None = None

    @shared_signature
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
        n_steps: int = 1,
        max_grad_norm: float = 1.0,
        exploration_std: float | tuple[float, float] = 1.0,
        exploration_decay: float = 2e-4,
        updates_per_game_step: float = 1.0,
        actor_reg: float = 0.0,
        target_policy_noise: float = 0.0,
        target_noise_clip: float = 0.5,
        policy_delay: int = 1,
        action_noise: ActionNoise | None = None,
        actor_gradient: Literal["per_drone", "joint"] = "per_drone",
        critic_dtype: Literal["float32", "bfloat16"] = "float32",
        optimize_memory_usage: bool = False,
        **kwargs: Unpack[MultiTeamKwargs],
    ) -> None:
        env = env_of(env, type(self).__name__)  # an env id, as SB3 takes one
        policy, shared = self._init_multi_team(policy, env, dict(kwargs), train_freq,
                                               optimize_memory_usage=optimize_memory_usage)
        if not is_int(policy_delay) or policy_delay < 1:
            raise ValueError(f"policy_delay must be an int >= 1 (1: every update; TD3 uses 2), got {policy_delay!r}")
        if action_noise is not None and not isinstance(action_noise, ActionNoise):
            raise TypeError(f"action_noise must be an SB3 ActionNoise (e.g. NormalActionNoise(mean, sigma)), got "
                            f"{type(action_noise).__name__}")
        for name, value in (("buffer_size", buffer_size), ("batch_size", batch_size)):
            if not is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not 0 < tau <= 1 or not 0 <= gamma <= 1:
            raise ValueError(f"need 0 < tau <= 1 and 0 <= gamma <= 1, got tau={tau}, gamma={gamma}")
        # ``not x > 0`` rather than ``x <= 0``: NaN fails every comparison, so it is refused here and does not
        # wait for the first gradient step to poison the weights. max_grad_norm=inf (no clipping) is allowed.
        if not _is_number(max_grad_norm) or not max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be a number > 0 (1.0 in the study), got {max_grad_norm!r}")
        if not _is_number(exploration_decay) or not 0 <= exploration_decay < math.inf:
            raise ValueError(f"exploration_decay must be a finite number >= 0 (2e-4 in the study), got "
                             f"{exploration_decay!r}")
        exploration_std = _check_exploration_std(exploration_std)
        if isinstance(exploration_std, tuple) and self._team_sizes and not plays_defence(self._team_sizes,
                                                                                          self._config):
            raise ValueError(f"exploration_std={exploration_std} is a (force, comm) pair of the defence game's "
                             "actions; this env's game has no comm action: give one std, e.g. exploration_std=0.3")
        _check_training_options(gradient_steps, updates_per_game_step, actor_reg, target_policy_noise,
                                target_noise_clip, actor_gradient, critic_dtype)
        if replay_buffer_class is not None and not (isinstance(replay_buffer_class, type)
                                                    and hasattr(replay_buffer_class, "sample")):
            raise TypeError(f"replay_buffer_class must be a replay buffer class, got {replay_buffer_class!r}")
        n_steps = check_n_steps(n_steps)
        if n_steps > 1 and not getattr(replay_buffer_class or TeamReplayBuffer, "supports_n_steps", False):
            raise ValueError(f"n_steps={n_steps} needs a replay buffer with n-step returns; "
                             f"{replay_buffer_class.__name__} has none (its supports_n_steps is False): "
                             "use n_steps=1 or a buffer class that supports them")
        self.max_grad_norm = max_grad_norm
        self.exploration_std = exploration_std
        self.exploration_decay = exploration_decay
        self.updates_per_game_step = float(updates_per_game_step)
        self.actor_reg = float(actor_reg)
        self.target_policy_noise = float(target_policy_noise)
        self.target_noise_clip = float(target_noise_clip)
        self.policy_delay = policy_delay
        self.actor_gradient = actor_gradient
        self.critic_dtype = critic_dtype
        # Fraction of a gradient step owed by earlier rounds (gradient_steps=-1 with a fractional ratio).
        self._update_carry = 0.0
        self._step_saturation: dict[str, float] = {}  # per team, of the latest gradient step
        self._last_saturation: dict[str, float] = {}  # per team, mean over the latest training round
        self._step_q: dict[str, float] = {}  # per team, mean Q(s, a) of the latest critic batch
        self._last_q_mean: dict[str, float] = {}  # per team, mean over the latest training round
        self._init_params = plain_init_params({
            "buffer_size": buffer_size, "replay_buffer_class": replay_buffer_class,
            "replay_buffer_kwargs": replay_buffer_kwargs, "learning_starts": learning_starts, "batch_size": batch_size,
            "tau": tau, "gamma": gamma, "train_freq": train_freq, "gradient_steps": gradient_steps,
            "n_steps": n_steps, "max_grad_norm": max_grad_norm, "exploration_std": exploration_std,
            "exploration_decay": exploration_decay, "updates_per_game_step": self.updates_per_game_step,
            "actor_reg": self.actor_reg, "target_policy_noise": self.target_policy_noise,
            "target_noise_clip": self.target_noise_clip, "policy_delay": policy_delay, "actor_gradient": actor_gradient,
            "critic_dtype": critic_dtype, **self._shared_init_params(shared),
        })
        super().__init__(
            policy, env, learning_rate, buffer_size=buffer_size, replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs, learning_starts=learning_starts,
            batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps,
            action_noise=action_noise, support_multi_env=True, sde_support=False,
            supported_action_spaces=(spaces.Box,), **self._sb3_args(shared),
        )
        # After SB3's constructor, which (from SB3 2.7) sets its own n_steps; ours builds the buffer.
        self.n_steps = n_steps
        if shared["_init_setup_model"]:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _policy_extra_kwargs(self) -> dict[str, Any]:
        """The multi-team base's set-up hook: a goal-mode (Dict) policy's goal scales; on another game than
        the defence game, the Q critics' action layout (every action value a "force", no comm part)."""
        if not plays_defence(self._team_sizes, self._config):
            given = dict((self.policy_kwargs or {}).get("critic_kwargs") or {})
            return {"critic_kwargs": {"force_dims": int(self.action_space.shape[0]), "comm_dims": 0, **given}}
        if not isinstance(self.observation_space, spaces.Dict):
            return {}
        # Blue's goal counts steps (up to max_cycles), red's is a radius: both enter the networks as O(1).
        return {"goal_scales": {"blue": 1.0 / self._game().max_cycles, "red": 1.0}}

    def _setup_algorithm(self) -> None:
        """The multi-team base's set-up hook: SB3's train frequency (the replay buffer is built per env
        layout, :meth:`_on_env_layout`)."""
        self._convert_train_freq()

    def _on_env_layout(self, layout: TeamLayout) -> None:
        """Build the replay buffer for ``layout`` (kept when the copies and team sizes are unchanged)."""
        buffer = getattr(self, "replay_buffer", None)
        if buffer is not None and buffer.team_layout.n_copies == layout.n_copies \
                and dict(buffer.team_layout.team_sizes) == dict(layout.team_sizes):
            return
        if buffer is not None:
            warn_dropped_buffer(buffer.size() * buffer.n_envs)
        self.replay_buffer = self._make_replay_buffer(layout)

    def _make_replay_buffer(self, layout: TeamLayout) -> TeamReplayBuffer:
        """The replay buffer as SB3 builds it: ``replay_buffer_class`` and ``replay_buffer_kwargs``."""
        buffer_class = self.replay_buffer_class or TeamReplayBuffer
        kwargs = dict(self.replay_buffer_kwargs or {})
        kwargs.setdefault("handle_timeout_termination", True)
        if self.n_steps > 1:
            kwargs.update(n_steps=self.n_steps, gamma=self.gamma)
        if getattr(buffer_class, "needs_env", False) is True:
            kwargs["env"] = self.env
        return buffer_class(self.buffer_size, self.observation_space, self.action_space, team_layout=layout,
                            device=self.device, **kwargs)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", *self.policy.optimizer_names()], []

    # ------------------------------------------------------------------ acting
    @property
    def exploration_noise_std(self) -> float:
        """Current std of the exploration noise on the force actions (decays with the episodes played per
        copy); the comm action's is :attr:`exploration_noise_stds` ``[1]``."""
        return self.exploration_noise_stds[0]

    @property
    def exploration_noise_stds(self) -> tuple[float, float]:
        """Current ``(force, comm)`` stds of the exploration noise, both decaying at the same rate."""
        n_agents = max(sum(self._team_sizes.values()), 1)
        factor = math.exp(-self.exploration_decay * self._episode_num / n_agents)
        force, comm = (self.exploration_std if isinstance(self.exploration_std, tuple)
                       else (self.exploration_std, self.exploration_std))
        return force * factor, comm * factor

    def _learning_team_actions(self, obs: Any, explore: bool, layout: TeamLayout | None = None) -> np.ndarray:
        """The multi-team base's hook: deterministic actor actions, plus exploration noise if ``explore``.

        Args:
            obs: VecEnv rows ``(n_rows, D)`` (or a dict of such), whole games.
            explore: add the Gaussian exploration noise (std :attr:`exploration_noise_stds`: the force std
                on every action value but the last, the comm std on the last), clipped to ``[-1, 1]``, on
                the learning teams' rows.
            layout: the rows' team layout (``None``: the env's, see ``_rows_layout``).

        Returns:
            Actions ``(n_rows, action_dim)``.
        """
        actions = self._policy_row_actions(obs, True, layout)
        if explore and self.action_noise is not None:
            learn_rows = self._learning_rows(len(actions), layout)
            # SB3 vectorises the noise over the VecEnv rows (one process per row, reset at its episode's end).
            noise = np.asarray(self.action_noise(), dtype=np.float64)
            noise = noise[learn_rows] if noise.ndim == 2 and len(noise) == len(actions) else noise
            actions[learn_rows] = np.clip(actions[learn_rows] + noise, -1.0, 1.0)
        elif explore:
            learn_rows = self._learning_rows(len(actions), layout)
            if isinstance(self.exploration_std, tuple):
                force, comm = self.exploration_noise_stds
                scale: float | np.ndarray = np.full(actions.shape[1], force)
                scale[-1] = comm  # the comm action is the last value: (force_x, force_y, comm)
            else:  # one float: a scalar scale, the draws the pinned runs of tests/maddpg/test_options.py use
                scale = self.exploration_noise_std
            noise = np.random.normal(0.0, scale, size=(len(learn_rows), actions.shape[1]))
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
    def _get_algorithm_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        # The fraction of a gradient step owed (fractional updates_per_game_step) decides when the next
        # update happens, so an exact resume needs it.
        return {"update_carry": float(self._update_carry)}, {}

    def _set_algorithm_state(self, state: dict[str, Any], arrays: dict[str, np.ndarray], where: str) -> None:
        carry = state.get("update_carry", 0.0)
        if not is_number(carry) or not 0.0 <= carry < 1e9:
            raise ValueError(f"{where}: training_state update_carry must be a number >= 0, got {carry!r}")
        self._update_carry = float(carry)

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> RolloutReturn:
        """SB3's rollout collection; with ``gradient_steps=-1`` the returned ``episode_timesteps`` (which
        SB3's ``learn`` passes to :meth:`train` as the number of gradient steps) becomes
        ``updates_per_game_step`` per game copy stepped instead of one per VecEnv row (drone)."""
        rollout = super().collect_rollouts(*args, **kwargs)
        if self.gradient_steps >= 0:
            return rollout
        n_agents = max(sum(self._team_sizes.values()), 1)
        owed = self._update_carry + self.updates_per_game_step * (rollout.episode_timesteps // n_agents)
        steps = int(math.floor(owed + 1e-9))  # the tolerance keeps 0.1 * 10 copies at exactly one step
        self._update_carry = max(owed - steps, 0.0)
        return rollout._replace(episode_timesteps=steps)

    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        ep_length = getattr(self.replay_buffer, "ep_length", None)
        if ep_length is not None and not (ep_length > 0).any():
            return  # an episode buffer (HER) samples finished episodes only: none yet
        self.policy.set_training_mode(True)
        lr = self.lr_schedule(self._current_progress_remaining)
        for team_policy in self.policy.teams.values():
            for opt in (team_policy.actor_optimizer, team_policy.critic_optimizer):
                for group in opt.param_groups:
                    group["lr"] = lr
        # Every logged value stays a tensor until the end of the call: one host sync per train(), not
        # one per team and step (on a GPU each .item() waits for the device).
        losses: dict[str, list[th.Tensor]] = {f"{t}/{k}": [] for t in self.learning_teams
                                              for k in ("critic_loss", "actor_loss")}
        saturation: dict[str, list[Any]] = {t: [] for t in self.learning_teams}
        q_means: dict[str, list[Any]] = {t: [] for t in self.learning_teams}
        stacks = self._team_stacks()
        for step in range(gradient_steps):
            samples = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            # TD3's delayed policy update: the actors and targets once per policy_delay critic updates.
            update_actor = (self._n_updates + step + 1) % self.policy_delay == 0
            if stacks is not None:  # every learning team in one batched step
                step_losses = self._train_teams_together(stacks, [samples[t] for t in self.learning_teams],
                                                         update_actor=update_actor)
            else:
                step_losses = [self._train_team(team, samples[team], update_actor=update_actor)
                               for team in self.learning_teams]
            for team, (critic_loss, actor_loss) in zip(self.learning_teams, step_losses):
                losses[f"{team}/critic_loss"].append(critic_loss)
                if actor_loss is not None:
                    losses[f"{team}/actor_loss"].append(actor_loss)
                # A subclass whose _train_team does not set it logs no saturation rather than a stale value.
                saturation[team].append(self._step_saturation.pop(team, math.nan))
                q_means[team].append(self._step_q.pop(team, math.nan))
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/learning_rate", lr)
        self.logger.record("train/exploration_std", self.exploration_noise_std)
        if isinstance(self.exploration_std, tuple):
            self.logger.record("train/exploration_std_comm", self.exploration_noise_stds[1])
        means = means_in_one_sync({**{("loss", k): v for k, v in losses.items()},
                                    **{("saturation", t): v for t, v in saturation.items()},
                                    **{("q_mean", t): v for t, v in q_means.items()}},
                                   skip_nan={"saturation", "q_mean"})
        for (kind, key), value in means.items():
            if kind == "loss":
                self._last_losses[key] = value
                self.logger.record(f"train/{key}", value)
            elif kind == "saturation":
                self._last_saturation[key] = value
                self.logger.record(f"train/{key}/action_saturation", value)
            else:
                # Returns here are bounded (about +-big_reward + tags): a q_mean far outside that is a critic
                # that diverged (overestimation), which the actor then chases into saturation (docs/learning.md).
                self._last_q_mean[key] = value
                self.logger.record(f"train/{key}/q_mean", value)

    def _team_stacks(self) -> dict[str, StackedNetwork] | None:
        """The learning teams' networks stacked for one batched step (:mod:`sb3_marl_gnn.maddpg.team_step`), or
        ``None``: one step per team (``batch_teams = False``, one learning team, teams of other shapes, or a
        subclass that overrides the per-team step's hooks)."""
        per_team_hooks = ("_train_team", "_actor_loss", "_target_actions")
        batch = self.device.type == "cuda" if self.batch_teams is None else bool(self.batch_teams)
        if not batch or any(getattr(type(self), h) is not getattr(MADDPG, h) for h in per_team_hooks):
            return None
        tps = [self.policy.teams[t] for t in self.learning_teams]
        cached = self._stacks_cache
        if cached is None or len(cached[0]) != len(tps) or any(a is not b for a, b in zip(cached[0], tps)):
            # Built once per set of team policies (a new policy after load or a size change gets its own).
            self._stacks_cache = cached = (tps, build_stacks(tps, self.actor_gradient == "joint"))
        return cached[1]

    def _train_teams_together(self, stacks: dict[str, StackedNetwork], batches: list[Any],
                              update_actor: bool = True) -> list[tuple[th.Tensor, th.Tensor | None]]:
        """:meth:`_train_team` of every learning team as one batched step (:func:`~sb3_marl_gnn.maddpg.team_step.
        train_teams_together`); the losses per team, in ``learning_teams`` order."""
        return train_teams_together(self, stacks, batches, update_actor=update_actor)

    def _critic_autocast(self) -> contextlib.AbstractContextManager:
        """The context of every critic forward pass: bfloat16 autocast on the model's device with
        ``critic_dtype="bfloat16"``, else nothing (float32, exactly as without the option)."""
        if self.critic_dtype == "bfloat16":
            return th.autocast(device_type=self.device.type, dtype=th.bfloat16)
        return contextlib.nullcontext()

    def _target_actions(self, tp: Any, next_obs: Any) -> th.Tensor:
        """The target actors' actions in the critic target, with TD3's target policy smoothing when
        ``target_policy_noise > 0``.

        Shapes: ``next_obs`` ``(B, n, D)`` -> ``(B, n, action_dim)`` in ``[-1, 1]``.
        """
        next_actions = tp.act(next_obs, target=True)
        if self.target_policy_noise > 0:
            noise = (th.randn_like(next_actions) * self.target_policy_noise).clamp(
                -self.target_noise_clip, self.target_noise_clip)
            next_actions = (next_actions + noise).clamp(-1.0, 1.0)
        return next_actions

    def _actor_loss(self, tp: Any, obs: Any, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The deterministic policy-gradient loss of one team (``actor_gradient``), plus ``actor_reg``.

        ``"per_drone"``: ``sum_i mean_B[-Q(x, a_1, ..., mu_i(o_i), ..., a_n)]``, drone ``i``'s action from
        its actor, the others replayed; the ``n`` variants go through the critic as one batch ``(n, B, ...)``.
        ``"joint"``: ``mean_B[-Q(x, mu_1(o_1), ..., mu_n(o_n))]``, one critic call. Both give the same
        gradient when Q is additive in the drones' actions. With ``actor_reg``, ``actor_reg *
        mean(pre_tanh ** 2)`` over every drone and action value is added. The critic's parameters get no
        gradient.

        Args:
            tp: the team's :class:`~sb3_marl_gnn.maddpg.policies.TeamPolicy`.
            obs: observations ``(B, n, D)`` (or a dict of such).
            actions: replayed actions ``(B, n, action_dim)``.

        Returns:
            The loss (a scalar tensor) and the current actors' actions ``(B, n, action_dim)``.
        """
        if self.actor_reg > 0:
            pre = tp.pre_activation(obs)
            own = th.tanh(pre)
        else:
            own = tp.act(obs)
        critic_params = list(tp.critic.parameters())
        for p in critic_params:  # the actor step needs gradients w.r.t. the actions only
            p.requires_grad_(False)
        try:
            with self._critic_autocast():
                if self.actor_gradient == "joint":
                    q = tp.q_value(obs, own)  # (B, 1)
                else:
                    # The n variants as one batch, sharing what does not depend on the replaced action.
                    q = tp.q_per_drone(obs, actions, own)  # (n, B, 1)
        finally:
            for p in critic_params:
                p.requires_grad_(True)
        q = q.float()
        loss = -q.mean() if self.actor_gradient == "joint" else -q.mean(dim=(1, 2)).sum()
        if self.actor_reg > 0:
            loss = loss + self.actor_reg * pre.pow(2).mean()
        return loss, own

    def _train_team(self, team: str, batch: Any, update_actor: bool = True) -> tuple[th.Tensor, th.Tensor | None]:
        """One critic update of ``team`` on a batch of its team transitions, and (``update_actor``) one
        actor update and the soft target updates; the actor loss is ``None`` without them (TD3's delay). The
        losses come back as detached 0-dim tensors (no host sync here; :meth:`train` syncs once).

        Also sets ``_step_saturation[team]`` (a 0-dim tensor): the share of the current actors' action values
        on the batch's observations (before the actor step, no noise) with ``|a| > 0.99``.

        Shapes: observations ``(B, n, D)``, actions ``(B, n, 3)``, rewards and dones ``(B, 1)``.
        """
        tp = self.policy.teams[team]
        obs, actions = batch.observations, batch.actions
        with th.no_grad():
            next_actions = self._target_actions(tp, batch.next_observations)
            with self._critic_autocast():
                next_q = tp.q_value(batch.next_observations, next_actions, target=True)
                if tp.n_critics == 2:  # TD3's clipped double Q: the smaller target curbs overestimation
                    next_q = th.minimum(next_q, tp.q_value(batch.next_observations, next_actions, target=True,
                                                           twin=True))
            # n-step samples carry their own factor, gamma ** (steps summed); one-step ones use gamma.
            discount = self.gamma if batch.discounts is None else batch.discounts
            target_q = batch.rewards + (1.0 - batch.dones) * discount * next_q.float()
        with self._critic_autocast():
            q = tp.q_value(obs, actions)
            q_twin = tp.q_value(obs, actions, twin=True) if tp.n_critics == 2 else None
        critic_loss = F.mse_loss(q.float(), target_q)
        if q_twin is not None:
            critic_loss = critic_loss + F.mse_loss(q_twin.float(), target_q)
        self._step_q[team] = q.detach().float().mean()
        tp.critic_optimizer.zero_grad()
        critic_loss.backward()
        clip_grad_norms(tp.critic_parameters(), self.max_grad_norm)
        tp.critic_optimizer.step()
        if not update_actor:
            return critic_loss.detach(), None

        actor_loss, own = self._actor_loss(tp, obs, actions)
        self._step_saturation[team] = (own.detach().abs() > 0.99).float().mean()
        tp.actor_optimizer.zero_grad()
        actor_loss.backward()
        clip_grad_norms(tp.actors.parameters(), self.max_grad_norm)
        tp.actor_optimizer.step()

        # Every target network of the team in one pass, in SB3's order (critic, twin, actors).
        pairs = [(tp.critic, tp.critic_target), (tp.critic_twin, tp.critic_twin_target), (tp.actors, tp.actors_target)]
        polyak_update_all([(net.parameters(), target.parameters()) for net, target in pairs if net is not None],
                          self.tau)
        return critic_loss.detach(), actor_loss.detach()

    # ------------------------------------------------------------------ learn, parameters, buffer
    def learn(self, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 20,
              tb_log_name: str = "MADDPG", reset_num_timesteps: bool = True, progress_bar: bool = False,
              ) -> MADDPG:
        """Train for ``total_timesteps`` drone steps. ``log_interval`` counts finished games (env copies)."""
        n_agents = sum(self._team_sizes.values())
        with torch_threads(self.n_threads):  # docs/design.md, "Threads"
            return super().learn(total_timesteps=total_timesteps, callback=callback,
                                 log_interval=log_interval * n_agents, tb_log_name=tb_log_name,
                                 reset_num_timesteps=reset_num_timesteps, progress_bar=progress_bar)

    def save_replay_buffer(self, path: Any) -> None:
        """Save the team replay buffer (arrays + JSON metadata, no pickle).

        Args:
            path: the file; ``.safetensors`` is added when missing, so ``load_replay_buffer`` takes the same
                argument (docs/replay_buffer.md).
        """
        self.replay_buffer.save(path)

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """Load a replay buffer saved by :meth:`save_replay_buffer` (it must match the env's layout).

        Args:
            path: the path given to ``save_replay_buffer`` (with or without ``.safetensors``; a format-1
                ``.npz`` of the same name is read too).
            truncate_last_traj: for a buffer with episodes (``truncate_last_trajectory``, as HER's),
                drop the unfinished last episode of each copy, as SB3 does; plain team buffers have none.

        The file is read into a new buffer and checked (layout, spaces, contents; a HER buffer's game
        against the env's) before it replaces the model's: a refused file leaves the model untouched. A
        model without an env (loaded without one) takes the buffer too; a buffer that needs the env (HER)
        is attached to it by ``set_env``.

        Raises:
            FileNotFoundError: if neither ``path``, ``path.safetensors`` nor ``path.npz`` exists.
            ValueError: if the file is not a buffer of the model's layout and spaces, holds values no run
                writes, or (HER) was filled in another game than the env's.
        """
        path = pathlib.Path(path)
        buffer_class = self.replay_buffer_class or TeamReplayBuffer
        buffer = buffer_class.load(path, device=self.device, team_layout=getattr(self, "_layout", None))
        if buffer.observation_space != self.observation_space or buffer.action_space != self.action_space:
            raise ValueError(f"{path}: the buffer holds observations {buffer.observation_space} and actions "
                             f"{buffer.action_space}, the model's are {self.observation_space} and "
                             f"{self.action_space}; it was filled in another game")
        if self.n_steps > 1:  # a sampling setting of the model, not of the file
            buffer.set_n_steps(self.n_steps, self.gamma)
        if hasattr(buffer, "set_env") and getattr(buffer_class, "needs_env", False) is True and self.env is not None:
            buffer.set_env(self.env)
        self.replay_buffer = buffer  # only now: every check above passed
        if hasattr(self.replay_buffer, "truncate_last_trajectory"):
            if truncate_last_traj:
                self.replay_buffer.truncate_last_trajectory()
            else:
                warnings.warn("the last trajectory of each copy is unfinished in the loaded buffer; learn with "
                              "reset_num_timesteps=False and the env's state to continue it", stacklevel=2)


def _is_number(x: Any) -> bool:
    """A real number (numpy's too), not a bool."""
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool)


def _check_exploration_std(value: Any) -> float | tuple[float, float]:
    """``exploration_std`` as a float or a ``(force, comm)`` tuple; ``ValueError`` saying how to fix it."""
    def ok(x: Any) -> bool:  # finite and >= 0: NaN or inf noise would make every action +-1 or NaN
        return 0 <= x < math.inf

    if _is_number(value):
        if not ok(value):
            raise ValueError(f"exploration_std must be a finite number >= 0, got {value}")
        return float(value)
    if isinstance(value, (tuple, list)) and len(value) == 2 and all(_is_number(v) for v in value):
        if not all(ok(v) for v in value):
            raise ValueError(f"exploration_std (force, comm) must both be finite numbers >= 0, got {tuple(value)}")
        return float(value[0]), float(value[1])
    raise ValueError(f"exploration_std must be a float or a (force, comm) pair of floats, e.g. (1.0, 0.5), "
                     f"got {value!r}")


def _check_training_options(gradient_steps: Any, updates_per_game_step: Any, actor_reg: Any,
                            target_policy_noise: Any, target_noise_clip: Any, actor_gradient: Any,
                            critic_dtype: Any) -> None:
    """``ValueError`` (naming the fix) for a bad update ratio, regulariser, smoothing or option name."""
    if not is_int(gradient_steps) or gradient_steps < -1:
        raise ValueError(f"gradient_steps must be an int >= 0, or -1 for updates_per_game_step gradient steps "
                         f"per game copy stepped; got {gradient_steps!r}")
    for name, value in (("updates_per_game_step", updates_per_game_step), ("actor_reg", actor_reg),
                        ("target_policy_noise", target_policy_noise), ("target_noise_clip", target_noise_clip)):
        if not is_number(value) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite float, got {value!r}")
    if updates_per_game_step <= 0:
        raise ValueError(f"updates_per_game_step must be > 0 (1.0 is the study's ratio), got {updates_per_game_step}; "
                         "to train less often use a smaller fraction, or train_freq")
    if gradient_steps >= 0 and updates_per_game_step != 1.0:
        raise ValueError(f"updates_per_game_step={updates_per_game_step} only applies with gradient_steps=-1 (the "
                         f"number of gradient steps then follows the game copies stepped); got "
                         f"gradient_steps={gradient_steps}: pass gradient_steps=-1")
    if actor_reg < 0:
        raise ValueError(f"actor_reg must be >= 0 (0 is off, 1e-3 is Lowe et al.'s), got {actor_reg}")
    if target_policy_noise < 0:
        raise ValueError(f"target_policy_noise must be >= 0 (0 is off, TD3 uses 0.2), got {target_policy_noise}")
    if target_noise_clip <= 0:
        raise ValueError(f"target_noise_clip must be > 0 (TD3 uses 0.5), got {target_noise_clip}")
    if actor_gradient not in ("per_drone", "joint"):
        raise ValueError(f"actor_gradient must be 'per_drone' or 'joint', got {actor_gradient!r}")
    if critic_dtype not in ("float32", "bfloat16"):
        raise ValueError(f"critic_dtype must be 'float32' or 'bfloat16', got {critic_dtype!r}")

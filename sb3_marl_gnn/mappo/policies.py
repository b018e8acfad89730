"""MAPPO team policies: decentralised Gaussian actors per drone, one centralised value per team, behind
the multi-team policy base :class:`~sb3_marl_gnn.common.policies.MultiTeamBasePolicy` (``docs/design.md``,
"The policy layer"), which routes VecEnv rows to their team's actors through the env's team layout.

``"GnnCriticPolicy"`` reads the team as a complete graph (GATv2 + GMT, :class:`sb3_marl_gnn.nn.VCritic`);
``"MlpCriticPolicy"`` reads the concatenated team observation (:class:`sb3_marl_gnn.nn.MlpVCritic`),
the ablation baseline. See docs/mappo.md and docs/design.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_marl_gnn.common.policies import MultiTeamBasePolicy
from sb3_marl_gnn.nn import make_critic
from sb3_marl_gnn.nn.entity import EntityActor, entity_critic
from sb3_marl_gnn.nn.teams import stackable, team_linear, teams_of

LOG_2PI_E = math.log(2 * math.pi * math.e)


class ValueNorm(nn.Module):
    """Running mean / variance of the value targets (Yu et al. 2022's ValueNorm, PopArt without the
    weight correction): the value net learns ``(R - mean) / std`` and its output is de-normalised.

    The statistics are exponential moving averages with a debiasing term (as Adam's), updated once
    per rollout; they are buffers, so they are saved and loaded with the weights.

    Args:
        beta: EMA decay per update (0.99: about the last 100 rollouts).
        epsilon: floor of the debiasing term.
        min_var: floor of the variance (targets that never vary are not blown up).

    Shapes:
        - ``update(x)``, ``normalize(x)``, ``denormalize(x)``: any shape, returns ``x``'s shape.
    """

    def __init__(self, beta: float = 0.99, epsilon: float = 1e-5, min_var: float = 1e-2) -> None:
        super().__init__()
        if not 0.0 <= beta < 1.0:
            raise ValueError(f"value_norm_beta must be in [0, 1), got {beta}")
        self.beta, self.epsilon, self.min_var = float(beta), float(epsilon), float(min_var)
        self.register_buffer("running_mean", th.zeros(()))
        self.register_buffer("running_mean_sq", th.zeros(()))
        self.register_buffer("debiasing_term", th.zeros(()))

    @th.no_grad()
    def update(self, x: th.Tensor) -> None:
        x = x.detach().float()
        self.running_mean.mul_(self.beta).add_((1 - self.beta) * x.mean())
        self.running_mean_sq.mul_(self.beta).add_((1 - self.beta) * (x * x).mean())
        self.debiasing_term.mul_(self.beta).add_(1 - self.beta)

    def mean_std(self) -> tuple[th.Tensor, th.Tensor]:
        """The debiased mean and std; ``(0, 1)`` before the first update."""
        seen = self.debiasing_term > self.epsilon
        debias = self.debiasing_term.clamp(min=self.epsilon)
        mean = self.running_mean / debias
        var = (self.running_mean_sq / debias - mean * mean).clamp(min=self.min_var)
        return th.where(seen, mean, th.zeros_like(mean)), th.where(seen, var.sqrt(), th.ones_like(var))

    def normalize(self, x: th.Tensor) -> th.Tensor:
        mean, std = self.mean_std()
        return (x - mean) / std

    def denormalize(self, x: th.Tensor) -> th.Tensor:
        mean, std = self.mean_std()
        return x * std + mean

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any) -> None:
        # A clear error instead of torch's generic one: a file from a model without value
        # normalisation, or a corrupted one, cannot silently leave the statistics at zero.
        for name in ("running_mean", "running_mean_sq", "debiasing_term"):
            value = state_dict.get(prefix + name)
            if value is None:
                raise ValueError(f"the value-normalisation state lacks {prefix + name!r}: the weights come from a "
                                 "model built with normalize_value=False; load them with normalize_value=False")
            if not isinstance(value, th.Tensor) or value.numel() != 1 or not th.isfinite(value).all():
                raise ValueError(f"the value-normalisation state {prefix + name!r} must be one finite number, got "
                                 f"{value!r}; the file is corrupt or from another model")
            if value.dim() != 0:
                state_dict[prefix + name] = value.reshape(())
        super()._load_from_state_dict(state_dict, prefix, *args)

    def extra_repr(self) -> str:
        return f"beta={self.beta}, epsilon={self.epsilon}"


@stackable
class GaussianTeamActors(nn.Module):
    """The Gaussian actors of one team: one MLP shared by its drones, or one per drone, batched.

    Each actor maps the drone's own observation to the mean of a diagonal Gaussian over the action;
    the log std is a learned vector per actor (state-independent, as SB3's PPO). Samples are *clipped*
    into ``[-1, 1]`` by the algorithm before the env sees them, and the buffer keeps the unclipped
    sample: the log-probability and entropy stay exact Gaussian ones (a tanh squash would need a
    Jacobian term and has no closed-form entropy), and it is what SB3's ``PPO`` does, so the two are
    compared like for like. The deterministic action is ``clip(mean, -1, 1)``.

    Per-drone actors (``share_parameters=False``) keep their weights stacked, ``(n_actors, out, in)``,
    and run as one batched matrix product over the drone axis: no Python loop over drones.

    Args:
        n_drones: drones in the team.
        obs_dim, action_dim: sizes of a drone's observation and action.
        share_parameters: one actor for the team (True) or one per drone.
        net_arch: hidden sizes (3 x 128, docs/design.md "Models"), ReLU.
        log_std_init: initial log std of every action value.
        entity: the policy's entity arguments: the mean is then the size-free
            :class:`~sb3_marl_gnn.nn.entity.EntityActor`'s pre-activation output, shared by the team (any
            team size, any slot count); None: the MLPs above.

    Shapes:
        - ``mean(obs)``: ``(*, n, obs_dim) -> (*, n, action_dim)`` (``n = n_drones``; any ``n`` when shared)
        - ``std()``: ``(n_actors, action_dim)``
    """

    def __init__(self, n_drones: int, obs_dim: int, action_dim: int, share_parameters: bool,
                 net_arch: tuple[int, ...], log_std_init: float, entity: dict[str, int] | None = None) -> None:
        super().__init__()
        self.n_drones, self.share_parameters = n_drones, share_parameters or entity is not None
        self.n_actors = 1 if self.share_parameters else n_drones
        self.action_dim = action_dim
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        self.entity_net = (EntityActor(entity["n_landmarks"], entity["extra_dim"], action_dim, net_arch,
                                       entity["embed_dim"], entity["heads"], count=entity.get("count", False))
                           if entity is not None else None)
        sizes = [obs_dim, *net_arch, action_dim] if entity is None else []
        for size_in, size_out in zip(sizes[:-1], sizes[1:]):
            self.weights.append(nn.Parameter(th.empty(self.n_actors, size_out, size_in)))
            self.biases.append(nn.Parameter(th.zeros(self.n_actors, size_out)))
        self.log_std = nn.Parameter(th.full((self.n_actors, action_dim), float(log_std_init)))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Orthogonal weights as in SB3's PPO: gain sqrt(2) on hidden layers, 0.01 on the mean layer
        (the first policy is nearly the same Gaussian everywhere); the entity actor's head likewise."""
        if self.entity_net is not None:
            layers = [m for m in self.entity_net.net.modules() if isinstance(m, nn.Linear)]
            for i, layer in enumerate(layers):
                nn.init.orthogonal_(layer.weight, gain=0.01 if i == len(layers) - 1 else math.sqrt(2))
                nn.init.zeros_(layer.bias)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            gain = 0.01 if i == last else math.sqrt(2)
            for a in range(self.n_actors):
                nn.init.orthogonal_(w.data[a], gain=gain)
            nn.init.zeros_(b)

    def mean(self, obs: th.Tensor) -> th.Tensor:
        if self.entity_net is not None:
            return self.entity_net.pre_activation(obs)
        h = obs
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            n_teams = teams_of(w, 3)
            if n_teams is not None:  # stacked team parameters (nn/teams.py): the rows are T blocks, team by team
                if self.share_parameters:
                    h = team_linear(h, w[:, 0], b[:, 0])
                else:
                    blocks = h.reshape(n_teams, -1, *h.shape[-2:])  # (T, rows, n, in)
                    out = th.einsum("tbni,tnoi->tbno", blocks, w) + b.unsqueeze(1)
                    h = out.reshape(*h.shape[:-1], w.shape[-2])
            elif self.share_parameters:
                h = F.linear(h, w[0], b[0])
            else:
                h = th.einsum("...ni,noi->...no", h, w) + b
            if i != last:
                h = F.relu(h)
        return h

    def std(self) -> th.Tensor:
        return self.log_std.exp()

    def log_prob_entropy(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Log-probability ``(*, n)`` of ``actions`` ``(*, n, A)`` and the entropy ``(*, n)``."""
        mean = self.mean(obs)
        log_std = self.log_std
        n_teams = teams_of(log_std, 2)
        if n_teams is not None:  # stacked team parameters: each block of rows with its team's log std
            shape = mean.shape[:-1]
            mean = mean.reshape(n_teams, -1, *mean.shape[-2:])  # (T, rows, n, A)
            actions = actions.reshape(mean.shape)
            log_std = log_std.unsqueeze(1)  # (T, 1, n_actors, A)
            z = (actions - mean) / log_std.exp()
            log_prob = (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
            entropy = (log_std + 0.5 * LOG_2PI_E).sum(-1).expand(log_prob.shape)
            return log_prob.reshape(shape), entropy.reshape(shape)
        z = (actions - mean) / log_std.exp()
        log_prob = (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        entropy = (log_std + 0.5 * LOG_2PI_E).sum(-1).expand(log_prob.shape)
        return log_prob, entropy

    def sample(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Unclipped actions ``(*, n, A)`` and their log-probabilities ``(*, n)``."""
        mean = self.mean(obs)
        if deterministic:
            actions = mean
        else:
            actions = mean + th.randn_like(mean) * self.log_std.exp()
        log_prob, _ = self.log_prob_entropy(obs, actions)
        return actions, log_prob

    def act_rows(self, obs: th.Tensor, drone: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Clipped actions ``(N, A)`` of rows ``obs`` ``(N, D)`` of the team's drones ``drone`` ``(N,)``."""
        if self.share_parameters:
            out, _ = self.sample(obs, deterministic)
            return out.clamp(-1.0, 1.0)
        n, total = self.n_drones, obs.shape[0]
        tiled = total % n == 0 and bool((drone.reshape(-1, n) == th.arange(n, device=drone.device)).all())
        if tiled:  # whole teams in drone order (the VecEnv case): one batched product
            out, _ = self.sample(obs.reshape(-1, n, obs.shape[-1]), deterministic)
            return out.reshape(total, -1).clamp(-1.0, 1.0)
        # Arbitrary drone indices (a hand-built batch): route each row through its own actor.
        out = obs.new_zeros((total, self.action_dim))
        for i in range(n):
            mask = drone == i
            if mask.any():
                single = obs[mask].unsqueeze(-2).expand(-1, n, -1)
                a, _ = self.sample(single, deterministic)
                out[mask] = a[:, i]
        return out.clamp(-1.0, 1.0)


class TeamActorCritic(nn.Module):
    """One team's actors, centralised value and value normaliser.

    Args:
        n_drones, obs_dim, action_dim, share_parameters, net_arch, log_std_init, entity: see
            :class:`GaussianTeamActors` (with ``entity`` the critic's node features are entity encodings:
            :func:`~sb3_marl_gnn.nn.entity.entity_critic`).
        critic: ``"gnn_v"`` or ``"mlp_v"`` (see :func:`sb3_marl_gnn.nn.make_critic`).
        critic_kwargs: critic sizes.
        normalize_value: keep a :class:`ValueNorm` (the critic then predicts normalised values).
        value_norm_beta: its EMA decay.

    Shapes:
        - ``value(obs)``: ``(B, n, obs_dim) -> (B,)`` in the critic's (normalised) units
    """

    def __init__(self, n_drones: int, obs_dim: int, action_dim: int, share_parameters: bool,
                 net_arch: tuple[int, ...], log_std_init: float, critic: str, critic_kwargs: dict[str, Any],
                 normalize_value: bool, value_norm_beta: float, entity: dict[str, int] | None = None) -> None:
        super().__init__()
        self.n_drones = n_drones
        self.actors = GaussianTeamActors(n_drones, obs_dim, action_dim, share_parameters, net_arch, log_std_init,
                                         entity)
        if entity is None:
            self.critic = make_critic(critic, obs_dim=obs_dim, n_nodes=n_drones, **critic_kwargs)
        else:
            self.critic = entity_critic(critic, entity, lambda dim, extra: make_critic(
                critic, obs_dim=dim, n_nodes=n_drones, **critic_kwargs, **extra))
        self.value_norm = ValueNorm(value_norm_beta) if normalize_value else None

    def value(self, obs: th.Tensor) -> th.Tensor:
        return self.critic(obs).squeeze(-1)

    def value_raw(self, obs: th.Tensor) -> th.Tensor:
        """The value in reward units ``(B,)``."""
        v = self.value(obs)
        return v if self.value_norm is None else self.value_norm.denormalize(v)


class MAPPOPolicy(MultiTeamBasePolicy):
    """One :class:`TeamActorCritic` per learning team, and one Adam over all of them.

    The teams' parameters are disjoint, so one Adam is the same as one per team; gradients are
    clipped per team and per part (actors, critic) by the algorithm.

    Args:
        observation_space, action_space: a drone's spaces.
        lr_schedule: learning rate schedule.
        team_sizes: drones per team in agent order, e.g. ``{"blue": 1, "red": 1}``.
        log_std_init: initial log std of the Gaussian actions (-0.5: std 0.61 for actions in [-1, 1]).
        normalize_value: value normalisation by running statistics (:class:`ValueNorm`).
        value_norm_beta: the running statistics' decay per rollout.
        **kwargs: the shared arguments of :class:`~sb3_marl_gnn.common.policies.MultiTeamBasePolicy`
            (``learning_teams``, ``share_parameters``, ``net_arch`` (3 x 128), ``critic_kwargs`` of the
            value critic, ``optimizer_class`` and ``optimizer_kwargs``: Adam, eps 1e-5 as SB3's PPO, fused).

    Raises:
        ValueError: for observations that are not a flat ``Box``, or an unknown team.
    """

    critic_kind = "gnn_v"
    adam_defaults = {"eps": 1e-5}  # as SB3's PPO
    observation_hint = "; MAPPO reads the plain game (make_defence_vec_env(..., goal_conditioned=False))"

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Schedule,
                 team_sizes: dict[str, int], *, log_std_init: float = -0.5, normalize_value: bool = True,
                 value_norm_beta: float = 0.99, **kwargs: Any) -> None:
        super().__init__(observation_space, action_space, team_sizes, **kwargs)
        # Agent order (the order of the grouped rollout observations), whatever order the caller gave.
        self.learning_teams = tuple(t for t in self.team_sizes if t in self.learning_teams)
        self.normalize_value = normalize_value
        self.team_slices: dict[str, slice] = {}
        start = 0
        for team in self.learning_teams:
            self.team_slices[team] = slice(start, start + self.team_sizes[team])
            start += self.team_sizes[team]
        self.teams = nn.ModuleDict({
            team: TeamActorCritic(self.team_sizes[team], self.obs_dim, self.action_dim, self.share_parameters,
                                  self.net_arch, log_std_init, self.critic_kind, self.critic_kwargs,
                                  normalize_value, value_norm_beta, self.entity)
            for team in self.learning_teams
        })
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    # ------------------------------------------------------------ rollouts (grouped teams)
    def forward(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Actions, team values and log-probabilities of grouped observations.

        Shapes:
            - **input:** ``obs`` ``(C, n, obs_dim)``, drones of the learning teams team by team
            - **output:** unclipped actions ``(C, n, A)``, values in reward units ``(C, K)``,
              log-probabilities ``(C, n)``
        """
        actions, log_probs, values = [], [], []
        for team, sl in self.team_slices.items():
            tp = self.teams[team]
            a, lp = tp.actors.sample(obs[:, sl], deterministic)
            actions.append(a)
            log_probs.append(lp)
            values.append(tp.value_raw(obs[:, sl]))
        return th.cat(actions, dim=1), th.stack(values, dim=1), th.cat(log_probs, dim=1)

    def sample_actions(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Unclipped actions ``(C, n, A)`` and log-probabilities ``(C, n)`` of grouped observations
        ``(C, n, obs_dim)``, without the values (the rollout computes those in one pass afterwards)."""
        actions, log_probs = [], []
        for team, sl in self.team_slices.items():
            a, lp = self.teams[team].actors.sample(obs[:, sl], deterministic)
            actions.append(a)
            log_probs.append(lp)
        return th.cat(actions, dim=1), th.cat(log_probs, dim=1)

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        """Team values in reward units ``(C, K)`` of grouped observations ``(C, n, obs_dim)``."""
        return th.stack([self.teams[t].value_raw(obs[:, sl]) for t, sl in self.team_slices.items()], dim=1)

    def evaluate_actions(self, team: str, obs: th.Tensor, actions: th.Tensor,
                         ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Normalised values ``(B,)``, log-probabilities and entropies ``(B, n)`` of one team's
        observations ``(B, n, D)`` and unclipped actions ``(B, n, A)``."""
        tp = self.teams[team]
        log_prob, entropy = tp.actors.log_prob_entropy(obs, actions)
        return tp.value(obs), log_prob, entropy

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """``{"<team>/actors": [...], "<team>/critic": [...]}``: the groups clipped separately."""
        out = {}
        for team, tp in self.teams.items():
            out[f"{team}/actors"] = list(tp.actors.parameters())
            out[f"{team}/critic"] = list(tp.critic.parameters())
        return out

    # ------------------------------------------------------------ acting on VecEnv rows
    def _act_team_rows(self, team: str, obs: th.Tensor, drone: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """The base's hook: clipped actions ``(N, A)`` of ``team``'s drones ``drone`` ``(N,)`` for rows
        ``obs`` ``(N, D)``; sampled from the Gaussians unless ``deterministic`` (clipped means)."""
        return self.teams[team].actors.act_rows(obs, drone, deterministic)


class GnnCriticPolicy(MAPPOPolicy):
    """MAPPO team policies whose values read the team graph (GATv2 + GMT, docs/design.md "Models")."""

    critic_kind = "gnn_v"


class MlpCriticPolicy(MAPPOPolicy):
    """Ablation baseline: each team's value is an MLP on the concatenated team observation."""

    critic_kind = "mlp_v"


def rows_status(obs: np.ndarray, status_index: int) -> np.ndarray:
    """Whether each row's drone is active, from its own status entry (1 active, 0 disabled)."""
    return obs[..., status_index] > 0.5

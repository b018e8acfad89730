"""Does a team critic learn pursuit from a good policy's data? (docs/learning.md, finding 3.)

Fills MADDPG's replay buffer with the scripted blue's own play (3v3 unless ``--n-blue/--n-red``; its
actions plus Gaussian noise, the scripted red against it, blue's pursuit shaping on), trains the critic
on that buffer, and reports on 64 evaluation states (step 2 of a game) the mean Q and the cosine between
``dQ/da`` at ``a = 0`` and the direction from each blue drone to its nearest red. With shaping, moving
toward the nearest red pays on the next step, so a critic that learned the game shows a cosine near 1.

    python benchmarks/critic_probe.py                                   # MLP twin critic, ~5 min on one core
    python benchmarks/critic_probe.py --policy GnnCriticPolicy --rounds 2
    python benchmarks/critic_probe.py --env-kwargs radar_pos_noise:0 radar_vel_noise:0 comm_noise:0
    python benchmarks/critic_probe.py --target scripted                 # evaluate the scripted blue itself
    python benchmarks/critic_probe.py --quick                           # seconds, a smoke test

One torch thread; prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.logger import configure  # noqa: E402

from sb3_marl_gnn import MADDPG, make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.envs.heuristics import scripted_blue, scripted_red  # noqa: E402
from sb3_marl_gnn.zoo.hyperparams import parse_key_values  # noqa: E402

GUARDED = {"gradient_steps": -1, "exploration_std": 0.3, "actor_reg": 1e-2, "target_policy_noise": 0.2,
           "policy_kwargs": {"n_critics": 2}}


def fill(model: MADDPG, env, n_steps: int, noise: float, seed: int) -> None:
    """``n_steps`` VecEnv steps of scripted blue (+ noise) against scripted red into the model's buffer."""
    rng = np.random.default_rng(seed)
    n = env.team_layout.n_agents
    is_blue = np.tile(np.arange(n) < env.config.n_blue, env.team_layout.n_copies)
    obs = env.reset()
    for _ in range(n_steps):
        actions = np.empty((len(obs), 3), np.float32)
        actions[is_blue] = np.clip(scripted_blue(obs[is_blue], env.config)
                                   + rng.normal(0.0, noise, (int(is_blue.sum()), 3)), -1, 1)
        actions[~is_blue] = scripted_red(obs[~is_blue], env.config)
        new_obs, rewards, dones, infos = env.step(actions)
        next_obs = new_obs.copy()
        for i in np.flatnonzero(dones):
            next_obs[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, next_obs, actions, rewards, dones, infos)
        obs = new_obs


def bootstrap_on_scripted_blue(model: MADDPG, config) -> None:
    """Make the critic's TD target use the scripted blue's next actions instead of the target actors':
    the critic then evaluates the policy that made the data (SARSA-like, no actor in the loop), which
    separates "can the critic learn how Q depends on a" from offline overestimation through the actor."""
    def target_actions(tp, next_obs: th.Tensor) -> th.Tensor:
        flat = next_obs.reshape(-1, next_obs.shape[-1]).cpu().numpy()
        return th.as_tensor(scripted_blue(flat, config)).reshape(*next_obs.shape[:-1], 3).to(next_obs.device)
    model._target_actions = target_actions


def probe(model: MADDPG, n_copies: int, seed: int, env_kwargs: dict, sizes: tuple[int, int]) -> tuple[float, float]:
    """``(mean Q, mean cosine of dQ/da at a = 0 with the direction to the nearest red)`` on fixed states."""
    env = make_defence_vec_env(n_envs=n_copies, n_blue=sizes[0], n_red=sizes[1], seed=seed, **env_kwargs)
    obs = env.reset()
    for _ in range(2):
        obs, *_ = env.step(np.zeros((len(obs), 3), np.float32))
    tp = model.policy.teams["blue"]
    nb = env.config.n_blue
    team_obs = th.as_tensor(obs.reshape(n_copies, env.team_layout.n_agents, -1)[:, :nb])
    actions = th.zeros(n_copies, nb, 3, requires_grad=True)
    q = tp.q_value(team_obs, actions)
    q.sum().backward()
    grad = actions.grad[..., :2].numpy()  # (copies, nb, 2)
    pos = env.core.pos
    to_red = pos[:, None, nb:] - pos[:, :nb, None]  # (copies, nb, n_red, 2)
    nearest = np.linalg.norm(to_red, axis=-1).argmin(-1)
    direction = np.take_along_axis(to_red, nearest[..., None, None], 2)[:, :, 0]
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    unit = grad / (np.linalg.norm(grad, axis=-1, keepdims=True) + 1e-12)
    return float(q.detach().mean()), float((unit * direction).sum(-1).mean())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="MlpCriticPolicy")
    parser.add_argument("--fill-steps", type=int, default=700, help="VecEnv steps of 16 copies into the buffer")
    parser.add_argument("--steps", type=int, default=2000, help="gradient steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--noise", type=float, default=0.3, help="std of the noise on the scripted blue")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-blue", type=int, default=3)
    parser.add_argument("--n-red", type=int, default=3)
    parser.add_argument("--env-kwargs", nargs="*", default=[],
                        help="game options, key:value (e.g. radar_pos_noise:0 radar_vel_noise:0 comm_noise:0)")
    parser.add_argument("--kwargs", nargs="*", default=[],
                        help="MADDPG arguments over the guarded ones, key:value (e.g. batch_size:1024)")
    parser.add_argument("--target", choices=("actor", "scripted"), default="actor",
                        help="next actions of the TD target: the target actors (MADDPG's) or the scripted blue's")
    parser.add_argument("--quick", action="store_true", help="tiny run (seconds)")
    args = parser.parse_args(argv)
    try:
        env_kwargs = {"blue_pursuit_shaping": 1.0, **parse_key_values(args.env_kwargs, "--env-kwargs")}
        model_kwargs = {**GUARDED, "batch_size": 128, **parse_key_values(args.kwargs, "--kwargs")}
    except ValueError as err:
        parser.error(str(err))
    if args.quick:
        args.fill_steps, args.steps, args.rounds = 20, 20, 1
    if min(args.fill_steps, args.steps, args.rounds, args.n_blue, args.n_red) < 1 or args.noise < 0:
        parser.error("--fill-steps, --steps, --rounds, --n-blue and --n-red must be >= 1 and --noise >= 0")
    th.set_num_threads(1)
    env = make_defence_vec_env(n_envs=16, n_blue=args.n_blue, n_red=args.n_red, seed=args.seed, **env_kwargs)
    model = MADDPG(args.policy, env, learning_teams=("blue",), opponent="heuristic", seed=args.seed,
                   **model_kwargs)
    model.set_logger(configure(None, []))
    if args.target == "scripted":
        bootstrap_on_scripted_blue(model, env.config)
    fill(model, env, args.fill_steps, args.noise, args.seed)
    rows = [(0, *probe(model, 64, 1000 + args.seed, env_kwargs, (args.n_blue, args.n_red)))]
    for k in range(1, args.rounds + 1):
        model.train(gradient_steps=args.steps, batch_size=model.batch_size)
        rows.append((k * args.steps, *probe(model, 64, 1000 + args.seed, env_kwargs, (args.n_blue, args.n_red))))
    print(f"\n{args.policy}, {args.n_blue}v{args.n_red}, {args.fill_steps * 16} team transitions of the scripted "
          f"blue (noise {args.noise}), "
          f"game options {env_kwargs}, arguments {model_kwargs}, TD target on the {args.target}'s next actions")
    print("| gradient steps | mean Q | cos(dQ/da, to nearest red) |\n|---|---|---|")
    for steps, q, cos in rows:
        print(f"| {steps} | {q:.2f} | {cos:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

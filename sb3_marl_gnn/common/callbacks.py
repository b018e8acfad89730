"""Callbacks of the library (``docs/design.md``, "The multi-team base"; ``docs/checkpoints.md``)."""

from __future__ import annotations

import os
import pathlib

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["CheckpointCallback"]


class CheckpointCallback(BaseCallback):
    """Write a checkpoint that resumes bit-for-bit every ``save_freq`` VecEnv steps, with rl-zoo's names:
    ``<save_path>/<name_prefix>_<num_timesteps>_steps.zip`` and, for an algorithm with a replay buffer,
    ``<name_prefix>_replay_buffer_<num_timesteps>_steps.npz``. The model file holds the training state
    (RNG states, the library env's state and ``VecNormalize`` statistics, ``_last_obs``, episode
    statistics), so there is no separate VecNormalize file. Resume with
    ``Algo.resume("<...>_steps.zip", env)`` (which finds the buffer by its name) and
    ``learn(m, reset_num_timesteps=False)``.

    Unlike SB3's ``CheckpointCallback``, which saves inside ``_on_step`` (after the env stepped but before
    the algorithm stored the transition, counted finished episodes and trained), the write waits for
    the next clean point of the learn loop: the start of the next rollout (after the training round of
    the rollout that reached the step) or the end of ``learn``. The file name carries the
    ``num_timesteps`` of that point; with ``train_freq=1`` it is the step that triggered it.

    Args:
        save_freq: checkpoint every ``save_freq`` calls of the callback, i.e. VecEnv steps (each of
            ``env.num_envs`` rows, so ``save_freq * num_envs`` timesteps), as SB3's.
        save_path: the folder (created if missing).
        name_prefix: the files' common prefix.
        save_replay_buffer: also write the replay buffer (needed for an exact resume of off-policy
            algorithms; large for a big buffer).
        verbose: 1 prints each path written.

    Raises:
        ValueError: if ``save_freq`` is not a positive int or ``name_prefix`` is empty or holds a path
            separator.
    """

    def __init__(self, save_freq: int, save_path: str | os.PathLike, name_prefix: str = "rl_model",
                 save_replay_buffer: bool = True, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(save_freq, bool) or not isinstance(save_freq, int) or save_freq < 1:
            raise ValueError(f"save_freq must be a positive int (VecEnv steps between checkpoints), got {save_freq!r}")
        if not isinstance(name_prefix, str) or not name_prefix or "/" in name_prefix or os.sep in name_prefix:
            raise ValueError(f"name_prefix must be a non-empty file name prefix without path separators, "
                             f"got {name_prefix!r}")
        self.save_freq = save_freq
        self.save_path = pathlib.Path(save_path)
        self.name_prefix = name_prefix
        self.save_replay_buffer = bool(save_replay_buffer)
        self._pending = False
        #: ``(model_path, buffer_path or None)`` of every checkpoint written, in order.
        self.written: list[tuple[pathlib.Path, pathlib.Path | None]] = []

    def _init_callback(self) -> None:
        if not callable(getattr(self.model, "checkpoint", None)):
            raise TypeError(f"CheckpointCallback needs a sb3_marl_gnn algorithm (with checkpoint()), got "
                            f"{type(self.model).__name__}; use stable_baselines3's CheckpointCallback for others")
        self.save_path.mkdir(parents=True, exist_ok=True)

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self._pending = True  # written at the next clean point of the learn loop
        return True

    def _on_rollout_start(self) -> None:
        if self._pending:
            self._write()

    def _on_training_end(self) -> None:
        # A learn() stopped early (another callback returned False) ends in the middle of a step: its
        # state is not a clean point, so no checkpoint is written then.
        if self._pending and self.model.num_timesteps >= self.model._total_timesteps:
            self._write()

    def _write(self) -> None:
        self._pending = False
        steps = self.model.num_timesteps
        model_path = self.save_path / f"{self.name_prefix}_{steps}_steps.zip"
        if self.save_replay_buffer:
            buffer_path = self.save_path / f"{self.name_prefix}_replay_buffer_{steps}_steps.npz"
            written = self.model.checkpoint(model_path, buffer_path)
        else:
            written = (self.model.save(model_path), None)
        self.written.append(written)
        if self.verbose >= 1:
            print(f"Saving checkpoint to {written[0]}" + (f" and {written[1]}" if written[1] else ""))

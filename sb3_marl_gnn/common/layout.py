"""The row layout shared by every vectorised env of the library (``docs/design.md``, "Rows and teams").

An SB3 ``VecEnv`` row is one drone. The library's envs are *copy-major*: row ``copy * n_agents + agent``,
with agents in ``possible_agents`` order (all blue drones, then all red drones). :class:`TeamLayout`
records which rows form which team of which copy, so algorithms can gather team graphs with one
fancy-index (``x[layout.rows[team]]``). Every part of the library routes rows through the env's layout
(buffers, acting, statistics, evaluation), so an env with any other assignment of rows works too; only
rows that come without an env (a PettingZoo agent dict, rows of another size) are read as copy-major.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class TeamLayout:
    """Which VecEnv rows belong to which team of which env copy.

    Attributes:
        n_copies: number of independent game copies in the VecEnv.
        team_sizes: drones per team, e.g. ``{"blue": 3, "red": 2}`` (insertion order = agent order).
        rows: per team, an ``int64`` array of shape ``(n_copies, team_size)``; ``rows[team][c, i]`` is
            the VecEnv row of drone ``i`` of ``team`` in copy ``c``.

    Shapes:
        - ``rows[team]``: ``(n_copies, team_sizes[team])``; for ``x`` of shape ``(n_rows, *feature)``,
          ``x[rows[team]]`` is ``(n_copies, team_size, *feature)``.
    """

    n_copies: int
    team_sizes: dict[str, int]
    rows: dict[str, np.ndarray] = field(repr=False)

    @classmethod
    def copy_major(cls, n_copies: int, team_sizes: dict[str, int]) -> TeamLayout:
        """The copy-major layout: row ``copy * n_agents + agent``.

        Args:
            n_copies: game copies, >= 1.
            team_sizes: drones per team in agent order.

        Returns:
            The layout.

        Raises:
            ValueError: if ``n_copies`` or a team size is below 1.
        """
        if n_copies < 1:
            raise ValueError(f"n_copies must be >= 1, got {n_copies}")
        n_agents = sum(team_sizes.values())
        base = np.arange(n_copies, dtype=np.int64)[:, None] * n_agents
        rows, offset = {}, 0
        for team, size in team_sizes.items():
            if size < 1:
                raise ValueError(f"team {team!r} must have at least one drone, got {size}")
            rows[team] = base + offset + np.arange(size, dtype=np.int64)[None, :]
            offset += size
        return cls(n_copies=n_copies, team_sizes=dict(team_sizes), rows=rows)

    @property
    def n_agents(self) -> int:
        """Drones per copy (all teams)."""
        return sum(self.team_sizes.values())

    @property
    def n_rows(self) -> int:
        """Total VecEnv rows (``n_copies * n_agents``)."""
        return self.n_copies * self.n_agents

    @property
    def teams(self) -> tuple[str, ...]:
        """Team names in agent order."""
        return tuple(self.team_sizes)

    def team_rows(self, team: str) -> tuple[np.ndarray, np.ndarray]:
        """The rows of ``team`` copy by copy, and each one's drone index in the team.

        Returns:
            ``(rows, drone)``, both ``int64`` of shape ``(n_copies * team_size,)``: ``rows`` is
            ``self.rows[team]`` flattened (copy 0's drones, then copy 1's ...), ``drone[i]`` the index of
            ``rows[i]``'s drone in its team.
        """
        rows = self.rows[team]
        return rows.reshape(-1), np.tile(np.arange(rows.shape[1], dtype=np.int64), rows.shape[0])

    def row_drones(self) -> np.ndarray:
        """Each row's drone index in its team, ``(n_rows,)`` ``int64``."""
        out = np.zeros(self.n_rows, dtype=np.int64)
        for team in self.teams:
            rows, drone = self.team_rows(team)
            out[rows] = drone
        return out

    def game_rows(self) -> np.ndarray:
        """One row per copy, ``(n_copies,)``: the first drone of the first team. A game ends for all its
        drones at once, so ``dones[layout.game_rows()]`` are the copies' done flags."""
        return self.rows[self.teams[0]][:, 0]

    def same_rows(self, other: TeamLayout) -> bool:
        """Whether ``other`` assigns every team's drones to the same rows."""
        return (self.n_copies == other.n_copies and dict(self.team_sizes) == dict(other.team_sizes)
                and all(np.array_equal(self.rows[t], other.rows[t]) for t in self.teams))

    def to_dict(self) -> dict:
        """Plain-data form (JSON-safe), e.g. for saving with a model.

        Returns:
            ``{"n_copies": int, "team_sizes": {team: int}}``.
        """
        return {"n_copies": self.n_copies, "team_sizes": dict(self.team_sizes)}

"""A plain multi-layer perceptron, the building block of the critic heads and of the MLP baselines."""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.nn.teams import TeamLinear


class MLP(nn.Module):
    """``Linear -> ReLU`` for every hidden size, then an optional output ``Linear``.

    Its linear layers are :class:`~sb3_marl_gnn.nn.teams.TeamLinear`, so it also runs with stacked team
    parameters (``nn/teams.py``).

    Args:
        in_channels: input size.
        hidden: hidden layer sizes, e.g. ``(64, 64)`` for "a 2-layer MLP of 64 units".
        out_channels: size of a final linear layer (no activation); ``None`` ends after the last
            hidden ReLU, so the MLP's output is ``hidden[-1]`` wide.

    Shapes:
        - **input:** :math:`(*, F_{in})`
        - **output:** :math:`(*, F_{out})` (``out_channels``, or ``hidden[-1]`` when it is ``None``)
    """

    def __init__(self, in_channels: int, hidden: Sequence[int], out_channels: int | None = None) -> None:
        super().__init__()
        check_int("in_channels", in_channels)
        sizes = [in_channels] + [check_int("hidden size", h) for h in hidden]
        layers: list[nn.Module] = []
        for size_in, size_out in zip(sizes[:-1], sizes[1:]):
            layers += [TeamLinear(size_in, size_out), nn.ReLU()]
        if out_channels is not None:
            layers.append(TeamLinear(sizes[-1], check_int("out_channels", out_channels)))
        if not layers:
            raise ValueError("an MLP needs at least one hidden layer or an out_channels")
        self.in_channels = in_channels
        self.out_channels = out_channels if out_channels is not None else sizes[-1]
        self.net = nn.Sequential(*layers)

    def reset_parameters(self) -> None:
        for module in self.net:
            if isinstance(module, nn.Linear):
                module.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)

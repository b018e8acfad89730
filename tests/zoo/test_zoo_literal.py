"""The safe literal parser: rl-zoo's strings are read, code is refused and never run."""

from __future__ import annotations

import pytest
import torch

from sb3_marl_gnn.zoo.literal import parse_literal


@pytest.mark.parametrize("text, expected", [
    # Strings as they appear in rl-baselines3-zoo's hyperparams/*.yml.
    ("dict(net_arch=[64, 64], activation_fn=nn.ReLU)", {"net_arch": [64, 64], "activation_fn": torch.nn.ReLU}),
    ("dict(log_std_init=-2, ortho_init=False, activation_fn=nn.GELU, net_arch=dict(pi=[256], vf=[256]))",
     {"log_std_init": -2, "ortho_init": False, "activation_fn": torch.nn.GELU,
      "net_arch": {"pi": [256], "vf": [256]}}),
    ("dict(net_arch=[400, 300], n_critics=2)", {"net_arch": [400, 300], "n_critics": 2}),
    ("dict(optimizer_class=th.optim.Adam, optimizer_kwargs=dict(eps=1e-5))",
     {"optimizer_class": torch.optim.Adam, "optimizer_kwargs": {"eps": 1e-5}}),
    ("{'norm_obs': True, 'norm_reward': False}", {"norm_obs": True, "norm_reward": False}),
    ("(1, 'episode')", (1, "episode")),
    ("[64, -3.5, None, 'a']", [64, -3.5, None, "a"]),
    ("nn.Tanh", torch.nn.Tanh),
])
def test_accepts_rl_zoo_strings(text, expected):
    assert parse_literal(text) == expected


@pytest.mark.parametrize("template", [
    "__import__('os').system('touch {f}')",
    "dict(a=__import__('os').system('touch {f}'))",
    "open('{f}', 'w')",
    "(lambda: open('{f}', 'w'))()",
    "[open('{f}', 'w') for _ in range(1)]",
    "{{k: open('{f}', 'w') for k in 'a'}}",
    "nn.ReLU.__subclasses__()",
    "nn.ReLU.__init__.__globals__",
    "th.nn.modules.activation.os",
    "dict(**{{'a': open('{f}', 'w')}})",
    "().__class__.__base__",
    "'{f}'[0]",
    "1 + 1",
])
def test_refuses_code_and_runs_nothing(template, tmp_path):
    sentinel = tmp_path / "sentinel"
    with pytest.raises(ValueError):
        parse_literal(template.format(f=sentinel))
    assert not sentinel.exists()


def test_unknown_bare_name_names_the_allowed_ones():
    with pytest.raises(ValueError, match="nn.ReLU"):
        parse_literal("dict(activation_fn=ReLU)")


def test_syntax_error_and_non_string():
    with pytest.raises(ValueError, match="cannot parse"):
        parse_literal("dict(a=")
    with pytest.raises(TypeError):
        parse_literal(3)

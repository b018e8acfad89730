"""The demo (python -m sb3_marl_gnn.demo): outcome counts, JSON and a GIF of one episode."""

from __future__ import annotations

import json

import pytest

from sb3_marl_gnn import demo


def test_demo_writes_gif_and_outcomes(tmp_path, capsys):
    result = demo.main(["--n-blue", "2", "--n-red", "2", "--episodes", "12", "--seed", "3", "--out", str(tmp_path)])
    from PIL import Image

    with Image.open(tmp_path / "episode.gif") as gif:
        assert gif.n_frames > 1
        assert gif.size == (400, 400)
        assert gif.n_frames == result["gif_frames"]
    data = json.loads((tmp_path / "outcomes.json").read_text())
    assert data["episodes"] == 12
    assert set(data["counts"]) == {"red_win", "blue_exit", "red_exit", "blue_win"}
    assert sum(data["counts"].values()) == 12
    assert sum(data["fractions"].values()) == pytest.approx(1.0)
    # The GIF replays episode 0 on the PettingZoo env: the same episode as copy 0 of the vec env.
    assert data["gif_outcome"] == data["episode_0_outcome"]
    assert "red_win" in capsys.readouterr().out


def test_play_scripted_counts_each_seed_once():
    a = demo.play_scripted(1, 1, episodes=7, seed=10, blue="passive")
    b = demo.play_scripted(1, 1, episodes=3, seed=13, blue="passive")
    assert a["outcomes"][3:6] == b["outcomes"]  # episode i is seeded seed + i, whatever the batch
    assert sum(a["counts"].values()) == 7


def test_unknown_policy_and_bad_episodes():
    with pytest.raises(ValueError, match="unknown policy"):
        demo.play_scripted(episodes=2, blue="random")
    with pytest.raises(ValueError, match="episodes"):
        demo.play_scripted(episodes=0)

"""benchmarks/cross_play.py's statistics: the pooled IQM over blue x red seed pairs is rliable's aggregate IQM
with the reds as tasks (the same point and stratified-bootstrap interval), and the pair matrices keep their
order. The script itself runs in tests/test_benchmarks.py (``--quick``, slow suite)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rliable")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cross_play():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec = importlib.util.spec_from_file_location("cross_play_under_test", ROOT / "benchmarks" / "cross_play.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_pooled_iqm_is_rliables_aggregate_iqm_with_reds_as_tasks(cross_play):
    from rliable import library, metrics

    scores = np.random.default_rng(3).uniform(size=(5, 4))
    est = cross_play.pooled_iqm(scores, reps=500, seed=7)
    np.random.seed(7)
    point, interval = library.get_interval_estimates(
        {"s": scores}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=500, confidence_interval_size=0.95)
    assert est.point == pytest.approx(float(np.asarray(point["s"]).reshape(-1)[0]))
    assert (est.low, est.high) == pytest.approx(tuple(np.asarray(interval["s"]).reshape(2)))
    assert est.low <= est.point <= est.high


def test_two_way_interval_brackets_the_point_and_is_seeded(cross_play):
    scores = np.random.default_rng(4).uniform(size=(5, 5))
    a, b = cross_play.two_way_iqm(scores, reps=300, seed=1), cross_play.two_way_iqm(scores, reps=300, seed=1)
    assert a == b and a.low <= a.point <= a.high
    constant = cross_play.two_way_iqm(np.full((3, 3), 0.25), reps=50)
    assert (constant.point, constant.low, constant.high) == pytest.approx((0.25, 0.25, 0.25))


def test_matrix_rows_are_blue_runs_and_columns_the_reds_in_order(cross_play):
    pairs = [{"group": "g", "trained": "3v3", "blue_run": b, "red_run": r, "blue_win_rate": 10 * i + j}
             for i, b in enumerate(["b1", "b2"]) for j, r in enumerate(["r1", "r2", "r3"])]
    pairs.append({"group": "other", "trained": "3v3", "blue_run": "b1", "red_run": "r1", "blue_win_rate": -1})
    m = cross_play.matrix(pairs, "g", "3v3", ["r3", "r1", "r2"], "blue_win_rate")
    np.testing.assert_array_equal(m, [[2, 0, 1], [12, 10, 11]])


def test_matrix_leaves_pairs_not_played_as_nan(cross_play):
    pairs = [{"group": "g", "trained": "5v5", "blue_run": b, "red_run": r, "blue_win_rate": 1.0}
             for b in ["r1", "r2"] for r in ["r1", "r2"] if b != r]
    m = cross_play.matrix(pairs, "g", "5v5", ["r1", "r2"], "blue_win_rate")
    assert np.isnan(m[0, 0]) and np.isnan(m[1, 1]) and m[0, 1] == m[1, 0] == 1.0


def test_masked_iqm_is_the_iqm_of_the_pairs_played(cross_play):
    from sb3_marl_gnn.zoo.intervals import iqm

    scores = np.random.default_rng(5).uniform(size=(5, 5))
    masked = scores.copy()
    np.fill_diagonal(masked, np.nan)
    est = cross_play.masked_iqm(masked, reps=500, seed=2)
    off_diagonal = scores[~np.eye(5, dtype=bool)]
    assert est.point == pytest.approx(float(iqm(off_diagonal)))
    assert est.point != pytest.approx(float(iqm(scores.reshape(-1))))  # the diagonal really is left out
    assert est.low <= est.point <= est.high
    # with nothing left out it is the same point as rliable's stratified bootstrap, and a like interval
    full, ref = cross_play.masked_iqm(scores, reps=2000, seed=2), cross_play.pooled_iqm(scores, reps=2000, seed=2)
    assert full.point == pytest.approx(ref.point)
    assert abs(full.low - ref.low) < 0.05 and abs(full.high - ref.high) < 0.05
    with pytest.raises(ValueError, match="at least one blue run"):
        cross_play.masked_iqm(np.full((2, 2), np.nan))


def test_masked_poi_matches_rliables_statistic_and_drops_the_pairs_not_played(cross_play):
    from sb3_marl_gnn.zoo.intervals import poi_statistic

    rng = np.random.default_rng(6)
    x, y = rng.uniform(size=(5, 4)), rng.uniform(size=(4, 4))
    assert cross_play.masked_poi(x, y, reps=200).point == pytest.approx(poi_statistic(x, y))
    # one X run is far better than every Y run, but only against red 0; left out there, X is always worse
    x2, y2 = np.zeros((2, 2)), np.full((3, 2), 0.5)
    x2[0, 0] = 1.0
    assert cross_play.masked_poi(x2, y2, reps=200).point == pytest.approx((0.5 + 0.0) / 2)
    x2[0, 0] = np.nan
    est = cross_play.masked_poi(x2, y2, reps=200)
    assert (est.point, est.low, est.high) == pytest.approx((0.0, 0.0, 0.0))


def test_two_way_interval_skips_pairs_not_played(cross_play):
    scores = np.full((4, 4), 0.3)
    np.fill_diagonal(scores, np.nan)
    est = cross_play.two_way_iqm(scores, reps=200, seed=3)
    assert (est.point, est.low, est.high) == pytest.approx((0.3, 0.3, 0.3))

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

"""Continual World metrics on hand-computed success matrices."""

import numpy as np
import pytest

from lifelong.metrics import aggregate_seeds, cw_metrics, forgetting, forward_transfer, mean_ci90

# Three tasks, hard boundaries. Rows: before training, after bucket 1, 2, 3.
M = np.array(
    [
        [0.1, 0.0, 0.2],
        [0.9, 0.1, 0.3],
        [0.5, 0.8, 0.2],
        [0.2, 0.4, 1.0],
    ]
)


def test_average_success_is_mean_of_last_row():
    assert cw_metrics(M, [0, 1, 2])["average_success"] == pytest.approx((0.2 + 0.4 + 1.0) / 3)


def test_forgetting_by_hand():
    # F_i = s_i(i) - s_i(N): 0.9-0.2, 0.8-0.4, 1.0-1.0
    np.testing.assert_allclose(forgetting(M, [0, 1, 2]), [0.7, 0.4, 0.0])
    assert cw_metrics(M, [0, 1, 2])["forgetting"] == pytest.approx(1.1 / 3)


def test_forward_transfer_by_hand():
    ref = [0.8, 0.6, 1.0]
    # D_1 = (0.9 + 0.1)/2 = 0.5, Dref = 0.4 -> (0.5-0.4)/0.6
    # D_2 = (0.8 + 0.1)/2 = 0.45, Dref = 0.3 -> 0.15/0.7
    # D_3 = (1.0 + 0.2)/2 = 0.6, Dref = 0.5 -> 0.1/0.5
    expected = [0.1 / 0.6, 0.15 / 0.7, 0.1 / 0.5]
    np.testing.assert_allclose(forward_transfer(M, [0, 1, 2], ref), expected)
    r = cw_metrics(M, [0, 1, 2], reference=ref)
    assert r["forward_transfer"] == pytest.approx(np.mean(expected))
    # the fixed 0.5 reference is only reported under its explicit name
    fixed = [(0.5 - 0.25) / 0.75, (0.45 - 0.25) / 0.75, (0.6 - 0.25) / 0.75]
    assert r["forward_transfer_fixed_ref_0.5"] == pytest.approx(np.mean(fixed))


def test_missing_reference_is_said_not_faked():
    r = cw_metrics(M, [0, 1, 2])
    assert "forward_transfer" not in r
    assert r["forward_transfer_reference"] == "missing"


def test_repeated_tasks_cw20_style():
    # two tasks seen twice (4 buckets), N counts stream positions
    m = np.array([[0, 0], [1, 0], [0, 1], [1, 0.5], [0.5, 1]], dtype=float)
    np.testing.assert_allclose(forgetting(m, [0, 1, 0, 1]), [0.5, 0.0, 0.5, 0.0])
    assert cw_metrics(m, [0, 1, 0, 1])["average_success"] == pytest.approx(0.75)


def test_blurry_stream_reports_only_success():
    r = cw_metrics(M, None)
    assert r["average_success"] == pytest.approx(1.6 / 3)
    assert "forgetting" not in r and "forward_transfer_fixed_ref_0.5" not in r


def test_bad_matrices_are_refused():
    with pytest.raises(ValueError, match="bucket tasks"):
        cw_metrics(M, [0, 1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        cw_metrics(M * 2, [0, 1, 2])
    with pytest.raises(ValueError, match="out of range"):
        cw_metrics(M, [0, 1, 5])


def test_confidence_interval_matches_student_t():
    r = mean_ci90([0.8, 0.9, 1.0])
    # std 0.1, sem 0.1/sqrt(3), t(0.95, df=2) = 2.920
    assert r["ci90"] == pytest.approx(2.920 * 0.1 / np.sqrt(3), rel=1e-3)
    agg = aggregate_seeds([{"average_success": 0.5, "name": "x"}, {"average_success": 0.7, "name": "y"}])
    assert set(agg) == {"average_success"}
    assert agg["average_success"]["mean"] == pytest.approx(0.6)
    assert agg["average_success"]["ci90"] == pytest.approx(6.314 * 0.1, rel=1e-3)

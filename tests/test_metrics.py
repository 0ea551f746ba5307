import numpy as np
import pytest

from harness import metrics


def test_eq_6_14_and_6_15_on_a_hand_computed_case():
    target = np.zeros((4, 3))
    actual = np.array([[0.003, 0.0, 0.004], [0.0, 0.0, 0.0], [-0.003, 0.0, -0.004], [0.0, 0.001, 0.0]])
    mean, std = metrics.axis_errors(target, actual)
    # |x| errors 3, 0, 3, 0 mm: mean 1.5, population std 1.5
    assert mean[0] == pytest.approx(1.5)
    assert std[0] == pytest.approx(1.5)
    assert mean[1] == pytest.approx(0.25)
    assert std[1] == pytest.approx(np.sqrt((0.25**2 * 3 + 0.75**2) / 4))
    # Euclidean errors 5, 0, 5, 1 mm
    e_mean, e_std = metrics.euclidean(target, actual)
    assert e_mean == pytest.approx(2.75)
    assert e_std == pytest.approx(np.sqrt(((5 - 2.75) ** 2 * 2 + 2.75**2 + 1.75**2) / 4))
    assert metrics.max_error(target, actual) == pytest.approx(5.0)
    assert metrics.rmse(target, actual) == pytest.approx(np.sqrt((25 + 25 + 1) / 4))


def test_std_is_population_not_sample():
    rng = np.random.default_rng(0)
    t, a = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    e = np.linalg.norm(t - a, axis=1) * 1000
    assert metrics.euclidean(t, a)[1] == pytest.approx(e.std(ddof=0))
    assert metrics.euclidean(t, a)[1] != pytest.approx(e.std(ddof=1))


def test_summary_has_every_column_in_mm():
    t = np.zeros((2, 3))
    a = np.array([[0.001, 0, 0], [0.001, 0, 0]])
    s = metrics.summarize(t, a)
    assert tuple(s) == metrics.METRIC_COLUMNS
    assert s["ex_mean_mm"] == pytest.approx(1.0)
    assert s["e_rmse_mm"] == pytest.approx(1.0)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError):
        metrics.summarize(np.zeros((3, 3)), np.zeros((2, 3)))

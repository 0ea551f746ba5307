import numpy as np
import pytest

from harness import UserError
from harness import trajectories as T
from harness_testplugin import arm_spec

SPEC = arm_spec()


def _steps(p):
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


@pytest.mark.parametrize("fn", [T.circle, T.infinity, T.star])
def test_shapes_have_constant_speed_laps_and_lie_in_the_plane(fn):
    p = fn(SPEC, laps=2, points_per_lap=80)
    assert p.shape == (160, 3)
    np.testing.assert_allclose(p[:80], p[80:])
    s = _steps(p[:80])
    assert s.std() / s.mean() < 0.03  # constant speed along the path (corners of the star cost a little)
    assert np.allclose(p[:, 2], SPEC.rest_position[2] - SPEC.trajectory_depth)


def test_circle_radius_and_centre_follow_the_spec():
    p = T.circle(SPEC, points_per_lap=50, laps=1)
    r = np.linalg.norm(p[:, :2] - np.asarray(SPEC.rest_position[:2]), axis=1)
    np.testing.assert_allclose(r, SPEC.trajectory_size, rtol=1e-9)
    p2 = T.circle(SPEC, size=0.01, depth=0.03, laps=1)
    assert np.allclose(np.linalg.norm(p2[:, :2], axis=1), 0.01)
    assert np.allclose(p2[:, 2], SPEC.rest_position[2] - 0.03)


def test_infinity_is_twice_as_wide_as_size_and_crosses_its_centre():
    p = T.infinity(SPEC, points_per_lap=400, laps=1)
    assert np.ptp(p[:, 0]) == pytest.approx(2 * SPEC.trajectory_size, rel=1e-3)
    assert np.ptp(p[:, 1]) == pytest.approx(SPEC.trajectory_size, rel=1e-2)
    assert np.linalg.norm(p[0, :2]) < 1e-12


def test_star_has_five_outer_points_and_the_pentagram_inner_radius():
    p = T.star(SPEC, points_per_lap=1000, laps=1)
    r = np.linalg.norm(p[:, :2], axis=1)
    assert r.max() == pytest.approx(SPEC.trajectory_size, rel=1e-3)
    assert r.min() == pytest.approx(SPEC.trajectory_size * 0.381966, rel=1e-2)
    ang = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    tips = ang[r > 0.999 * r.max()]
    assert len(np.unique(np.round(tips))) == 5


def test_random_spline_starts_at_rest_stays_inside_and_is_seeded():
    a = T.random_spline(SPEC, seed=3, n_points=60)
    b = T.random_spline(SPEC, seed=3, n_points=60)
    c = T.random_spline(SPEC, seed=4, n_points=60)
    assert a.shape == (60, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_allclose(a[0], SPEC.rest_position, atol=1e-12)
    T.check_inside(a, SPEC)
    s = _steps(a)
    assert s.std() / s.mean() < 0.02


def test_random_spline_uses_the_robot_sampler():
    calls = []

    def sampler(n, rng):
        calls.append(n)
        return np.asarray(SPEC.rest_position) + rng.uniform(-0.01, 0.01, size=(n, 3))

    p = T.random_spline(SPEC, seed=0, sampler=sampler)
    assert calls == [5]
    assert np.abs(p - np.asarray(SPEC.rest_position)).max() < 0.02


def test_outside_the_workspace_is_refused_with_the_point():
    with pytest.raises(UserError, match="leaves the workspace of test-arm: point 0"):
        T.build("circle-v1", SPEC, {"size": 0.5})


def test_build_adds_an_unscored_lead_in_from_rest():
    tr = T.build("circle-v1", SPEC, {"laps": 1, "points_per_lap": 30}, lead_in_s=3.0)
    assert tr.n_lead_in == 30
    assert len(tr.scored) == 30
    np.testing.assert_allclose(tr.points[tr.n_lead_in - 1], tr.scored[0])  # holds the start
    first_step = np.linalg.norm(tr.points[0] - np.asarray(SPEC.rest_position))
    assert first_step < np.linalg.norm(tr.scored[0] - np.asarray(SPEC.rest_position)) / 5


def test_build_refuses_unknown_parameters():
    with pytest.raises(UserError, match="has no parameter 'radius'"):
        T.build("circle-v1", SPEC, {"radius": 0.01})


def test_csv_trajectory(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text("x,y,z\n0,0,-0.21\n0.01,0,-0.21\n0.01,0.01,-0.21\n")
    p = T.from_csv(SPEC, path=f)
    assert p.shape == (3, 3)
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,-0.21\n0,0\n")
    with pytest.raises(UserError, match="bad.csv:2"):
        T.from_csv(SPEC, path=bad)
    nan = tmp_path / "nan.csv"
    nan.write_text("0,0,-0.21\n0,nan,0\n")
    with pytest.raises(UserError, match="finite"):
        T.from_csv(SPEC, path=nan)


def test_a_generator_with_open_keywords_takes_every_parameter():
    """Contract 1.0 documented generators as ``factory(spec, *, seed=0, **params)``."""
    from harness.trajectories import _typed_params

    def old_style(spec, *, seed=0, **params):
        return params

    def named(spec, *, seed=0, laps: int = 1):
        return laps

    assert _typed_params("old", old_style, {"laps": 2, "radius_m": 0.03}) == {"laps": 2, "radius_m": 0.03}
    with pytest.raises(UserError, match="has no parameter 'radius_m'"):
        _typed_params("named", named, {"laps": 2, "radius_m": 0.03})

"""Shared controller helpers: the quintic lane-change reference and the error state."""

import numpy as np
import pytest

from controllers.planning.trajectory import Trajectory, quintic_lane_change, quintic_profile, tracking_error


def test_quintic_profile_boundary_conditions():
    p, dp, ddp = quintic_profile(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(p, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(dp[[0, 2]], 0.0)
    np.testing.assert_allclose(ddp, 0.0, atol=1e-12)
    assert dp[1] == pytest.approx(1.875)  # peak slope of the minimum-jerk quintic


def test_quintic_lane_change_matches_finite_differences():
    speed, Ts = 15.0, 0.01
    tr = quintic_lane_change(x0=10.0, y0=4.0, y1=0.0, speed_mps=speed, duration_s=4.0, Ts=Ts)
    assert tr.y[0] == pytest.approx(4.0) and tr.y[-1] == pytest.approx(0.0)
    np.testing.assert_allclose(np.diff(tr.x), speed * Ts)
    # heading is the slope of the path, yaw rate its time derivative
    slope = np.gradient(tr.y, tr.x)
    np.testing.assert_allclose(np.tan(tr.psi), slope, atol=2e-4)
    np.testing.assert_allclose(tr.psi_dot[1:-1], np.gradient(tr.psi, Ts)[1:-1], atol=2e-3)
    # peak lateral acceleration of a 4 m, 4 s quintic: 5.77 * 4 / 16 m/s^2
    assert np.max(np.abs(np.gradient(np.gradient(tr.y, Ts), Ts))) == pytest.approx(5.7735 * 4 / 16, rel=1e-2)


def test_quintic_lane_change_delay_keeps_straight_start():
    tr = quintic_lane_change(0.0, 4.0, 0.0, 15.0, 4.0, 0.05, t_start_s=1.0)
    before = tr.t <= 1.0
    np.testing.assert_allclose(tr.y[before], 4.0)
    np.testing.assert_allclose(tr.psi_dot[before], 0.0)


@pytest.mark.parametrize(
    "name,kwargs", [("speed_mps", {"speed_mps": 0.0}), ("duration_s", {"duration_s": -1.0}), ("Ts", {"Ts": np.nan})]
)
def test_quintic_lane_change_rejects_bad_values(name, kwargs):
    args = dict(x0=0.0, y0=0.0, y1=4.0, speed_mps=15.0, duration_s=4.0, Ts=0.05) | kwargs
    with pytest.raises(ValueError, match=name):
        quintic_lane_change(**args)


def test_trajectory_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="psi"):
        Trajectory(t=np.zeros(3), x=np.zeros(3), y=np.zeros(3), psi=np.zeros(2), psi_dot=np.zeros(3))


def test_tracking_error_on_straight_path():
    tr = quintic_lane_change(0.0, 4.0, 4.0, 15.0, 4.0, 0.05)  # y0 == y1: a straight line at y = 4
    ego = np.array([20.3, 4.5, 0.1, 0.2, 0.05, 0.0, 15.0])  # x, y, psi, vy, r, delta, vx
    e_y, de_y, e_psi, de_psi, psi_dot_ref = tracking_error(ego, tr)
    assert e_y == pytest.approx(0.5)
    assert e_psi == pytest.approx(0.1)
    assert de_y == pytest.approx(0.2 + 15.0 * 0.1)
    assert de_psi == pytest.approx(0.05)
    assert psi_dot_ref == pytest.approx(0.0)


def test_tracking_error_is_continuous_along_a_curved_path():
    tr = quintic_lane_change(0.0, 4.0, 0.0, 15.0, 4.0, 0.05)
    xs = np.linspace(5.0, 55.0, 400)
    errors = np.array([tracking_error(np.array([x, np.interp(x, tr.x, tr.y) + 0.3, 0, 0, 0, 0, 15.0]), tr)[0] for x in xs])
    assert np.all(np.abs(errors - 0.3) < 0.01)
    assert np.max(np.abs(np.diff(errors))) < 1e-3

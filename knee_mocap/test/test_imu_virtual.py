"""Knee angle from virtual ADXL335 accelerometers computed from the Vicon sample, against the markers."""
from __future__ import annotations

import numpy as np
import pytest

from knee_mocap.accel import STANDARD_GRAVITY_M_S2, read_accelerometer_log, write_accelerometer_log
from knee_mocap.angles import compute_knee_angles
from knee_mocap.recording import load_recording
from knee_mocap.virtual_imu import (
    VirtualImuConfig, imu_knee_angles, virtual_accelerometer_log, virtual_specific_force)

from conftest import PIG_WALK


@pytest.fixture(scope='module')
def rec():
    return load_recording(PIG_WALK)


@pytest.fixture(scope='module')
def pig_angles(rec):
    return compute_knee_angles(rec, method='pig')


def _rmse_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.rad2deg(np.sqrt(np.nanmean((a - b) ** 2))))


def test_virtual_sensors_feel_one_g_plus_walking_accelerations(rec) -> None:
    f = virtual_specific_force(rec)
    assert set(f) == {'left_thigh', 'left_shank', 'right_thigh', 'right_shank'}
    for name, v in f.items():
        g = np.linalg.norm(v, axis=1) / STANDARD_GRAVITY_M_S2
        # |f| = |p'' + g| averages a little above 1 g (the movement adds in quadrature);
        # peaks stay within the ADXL335's ±3 g range in level walking
        assert 0.97 < np.nanmean(g) < 1.25, name
        assert 1.2 < np.nanmax(g) < 3.0, name
    still = virtual_specific_force(rec, config=VirtualImuConfig(include_motion_acceleration=False))
    assert np.allclose(np.linalg.norm(still['left_thigh'], axis=1), STANDARD_GRAVITY_M_S2)


def test_gravity_only_path_reproduces_the_marker_angle(rec, pig_angles) -> None:
    """Noise + 10-bit quantisation + frames alone: the accelerometer knee angle is within 3 deg."""
    log = virtual_accelerometer_log(rec, seed=7, config=VirtualImuConfig(include_motion_acceleration=False))
    assert log.counts['left_shank'].max() <= 1023 and log.counts['left_shank'].min() >= 0
    ang = imu_knee_angles(log, cutoff_hz=6.0)
    for side in ('left', 'right'):
        rmse = _rmse_deg(ang[side].flexion_rad, pig_angles.flexion_rad[side])
        # measured 2.7 deg left, 1.4 deg right: the sagittal angle in each segment's own plane vs the
        # Plug-in Gait Cardan flexion, plus noise and quantisation (1 LSB = 0.56 deg at 1 g)
        assert rmse < 3.0, (side, rmse)
        assert _rmse_deg(ang[side].thigh_inclination_rad, pig_angles.thigh_inclination_rad[side]) < 3.0


def test_walking_accelerations_dominate_the_accelerometer_knee_angle_error(rec, pig_angles, tmp_path) -> None:
    """The thesis's accelerometer path on realistic (virtual) sensors: RMSE against the marker angle.

    Measured with seed 1, sensors at 0.8 of the segment towards the proximal joint, 2 Hz low-pass:
    18.5 deg RMSE on both sides against Plug-in Gait flexion (swing peak ~60 deg), correlation
    0.64 (mid-segment sensors: 22-26 deg, correlation < 0.25).  Gravity and the segment's own
    acceleration share the gait frequency, so no low-pass separates them (a 1 Hz cutoff alone
    costs 15 deg by flattening the swing peak); the hip alone accelerates ~1.5 m/s² rms, worth
    ~8 deg of thigh inclination even with the rotation terms removed.
    """
    log = virtual_accelerometer_log(rec, seed=1)
    # the same readings survive a round trip through the documented log format
    path = write_accelerometer_log(tmp_path / 'virtual.csv', log.time_s, log.counts, unit='counts',
                                   rate_hz=log.rate_hz, params=log.params)
    back = read_accelerometer_log(path)
    for name in log.sensors:
        assert np.array_equal(back.counts[name], log.counts[name])
    ang = imu_knee_angles(back)
    gravity_only = imu_knee_angles(virtual_accelerometer_log(
        rec, seed=1, config=VirtualImuConfig(include_motion_acceleration=False)), cutoff_hz=6.0)
    for side, expected in (('left', 18.5), ('right', 18.5)):
        rmse = _rmse_deg(ang[side].flexion_rad, pig_angles.flexion_rad[side])
        assert rmse == pytest.approx(expected, abs=2.0), (side, rmse)
        assert rmse > 5 * _rmse_deg(gravity_only[side].flexion_rad, pig_angles.flexion_rad[side])
        # the estimate still follows the gait: correlated with the marker angle
        ok = np.isfinite(pig_angles.flexion_rad[side])
        r = np.corrcoef(ang[side].flexion_rad[ok], pig_angles.flexion_rad[side][ok])[0, 1]
        assert r > 0.5, (side, r)


def test_seed_makes_virtual_logs_reproducible(rec) -> None:
    a = virtual_accelerometer_log(rec, seed=3)
    b = virtual_accelerometer_log(rec, seed=3)
    c = virtual_accelerometer_log(rec, seed=4)
    assert np.array_equal(a.counts['left_thigh'], b.counts['left_thigh'])
    assert not np.array_equal(a.counts['left_thigh'], c.counts['left_thigh'])

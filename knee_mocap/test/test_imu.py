"""Inclination from gravity, knee angle, and double integration with drift control.

Real-data validation: stride length per stride from the foot IMU of ``imu-foot-walk`` against the
simultaneous optical foot markers.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from knee_mocap.accel import STANDARD_GRAVITY_M_S2
from knee_mocap.imu import (
    ImuRecording, accel_knee_angles, detect_foot_flat, foot_flat_index, foot_trajectory, plot_drift, read_imu_csv,
    integrate_naive, integrate_with_drift_control, knee_flexion_from_inclinations,
    segment_inclination, stride_lengths)

from conftest import IMU_WALK

G = STANDARD_GRAVITY_M_S2
IMU_RATE_HZ = 204.8     # PROVENANCE.md
MOCAP_RATE_HZ = 100.0


def _specific_force_of_tilted_segment(theta: np.ndarray) -> np.ndarray:
    """Static sensor (y proximal, x anterior) on a segment tilted by theta: f = g (sin, cos, 0)."""
    return G * np.column_stack([np.sin(theta), np.cos(theta), np.zeros_like(theta)])


def test_inclination_of_static_tilts_is_exact() -> None:
    theta = np.deg2rad(np.linspace(-80, 80, 400))
    got = segment_inclination(_specific_force_of_tilted_segment(theta), 100.0, cutoff_hz=49.0)
    # a 4th-order zero-phase filter at 0.98 Nyquist leaves a smooth ramp almost unchanged
    assert np.abs(got - theta)[5:-5].max() < np.deg2rad(0.05)


def test_knee_angle_from_swinging_leg_and_lowpass_rejects_vibration() -> None:
    rate = 100.0
    t = np.arange(0, 4, 1 / rate)
    thigh = np.deg2rad(20) * np.sin(2 * np.pi * 0.9 * t)
    shank = thigh - np.deg2rad(30) * (1 - np.cos(2 * np.pi * 0.9 * t))
    rng = np.random.default_rng(0)
    # 25 Hz vibration of 2 m/s² plus 0.2 m/s² white noise per sensor: the 6 Hz low-pass removes
    # the vibration and leaves 0.2 * sqrt(2 * 6 / 100) = 0.07 m/s², i.e. ~0.4 deg per segment
    vib = 2.0 * np.sin(2 * np.pi * 25 * t)[:, None]
    ang = accel_knee_angles(t, _specific_force_of_tilted_segment(thigh) + vib + rng.normal(0, 0.2, (t.size, 3)),
                            _specific_force_of_tilted_segment(shank) + vib + rng.normal(0, 0.2, (t.size, 3)),
                            rate, cutoff_hz=6.0)
    truth = knee_flexion_from_inclinations(thigh, shank)
    inner = slice(25, -25)     # forward-backward filter end transients: 0.25 s at each end
    assert np.sqrt(np.mean((ang.flexion_rad - truth)[inner] ** 2)) < np.deg2rad(1.0)
    assert np.sqrt(np.mean((ang.thigh_inclination_rad - thigh)[inner] ** 2)) < np.deg2rad(0.7)
    # flexion is positive here (shank behind the thigh) and reaches 60 deg
    assert np.rad2deg(ang.flexion_rad.max()) == pytest.approx(60.0, abs=2.0)


def test_inclination_rejects_cutoff_above_nyquist() -> None:
    with pytest.raises(ValueError, match='cutoff_hz'):
        segment_inclination(np.zeros((100, 3)), 100.0, cutoff_hz=60.0)


def test_drift_control_bounds_the_error_of_biased_double_integration() -> None:
    """Steps: from rest, the foot moves 1.2 m in 0.6 s, rests 0.5 s, ten times; biased accelerometer."""
    rate = 200.0
    move, rest, stride = 0.6, 0.5, 1.2
    t_cycle = np.arange(-rest, move, 1 / rate)          # rest first: recordings start standing
    tau = np.clip(t_cycle / move, 0, 1)
    x_cycle = stride * (tau - np.sin(2 * np.pi * tau) / (2 * np.pi))    # smooth rest-to-rest
    a_cycle = np.where(t_cycle >= 0, stride * 2 * np.pi / move ** 2 * np.sin(2 * np.pi * tau), 0.0)
    n_cycles = 10
    final_rest = int(rest * rate)                       # ... and end standing
    x = np.concatenate([x_cycle + k * stride for k in range(n_cycles)] + [np.full(final_rest, n_cycles * stride)])
    a = np.concatenate([np.tile(a_cycle, n_cycles), np.zeros(final_rest)])
    rest_mask = np.concatenate([np.tile(t_cycle < -0.02, n_cycles), np.ones(final_rest, bool)])
    bias = 0.05                       # m/s², about 5 mg: a typical uncalibrated accelerometer bias
    acc = np.column_stack([a + bias, np.full_like(a, bias)])
    _, p_naive = integrate_naive(acc, rate)
    _, p_fixed = integrate_with_drift_control(acc, rate, rest_mask, level_axes=(1,))
    duration = x.size / rate
    err_naive = np.abs(p_naive[:, 0] - (x - x[0])).max()
    err_fixed = np.abs(p_fixed[:, 0] - (x - x[0])).max()
    # uncorrected: 0.5 b T^2 (physics of a constant bias), within the integration rounding
    assert err_naive == pytest.approx(0.5 * bias * duration ** 2, rel=0.05)
    assert np.abs(p_naive[:, 1]).max() == pytest.approx(0.5 * bias * duration ** 2, rel=0.05)
    # corrected: linear de-drifting removes a constant bias; what is left is the trapezoid rule's
    # error (0.3 mm a stride at 200 Hz): < 5 mm after 10 strides
    assert err_fixed < 0.005
    assert np.abs(p_fixed[:, 1]).max() < 1e-3          # the level axis stays on the floor


def _load_imu_foot() -> tuple[ImuRecording, np.ndarray, list[str]]:
    # the gaitmap sample's gyroscope is in deg/s (swing peaks ~330; PROVENANCE.md says rad/s)
    imu = read_imu_csv(str(IMU_WALK / 'imu_sample.csv'), IMU_RATE_HZ, gyro_unit='deg/s')
    mocap = np.loadtxt(IMU_WALK / 'mocap_sample.csv', delimiter=',', skiprows=2)
    with open(IMU_WALK / 'mocap_sample.csv', encoding='utf-8') as f:
        names = f.readline().strip().split(',')
    return imu, mocap, names


def _foot_markers(mocap: np.ndarray, names: list[str], side: str) -> np.ndarray:
    """Mean of the foot's markers (TOE, FCC, FM5), mm -> m."""
    prefix = 'L_' if side == 'left' else 'R_'
    cols = [k for k, n in enumerate(names) if n.startswith(prefix)]
    assert len(cols) == 9
    return mocap[:, cols].reshape(mocap.shape[0], 3, 3).mean(axis=1) / 1000.0


def _stride_anchors(gyr: np.ndarray, side: str) -> list[tuple[int, int]]:
    """Mid-stance anchors of consecutive strides listed in stride_borders_sample.csv."""
    with open(IMU_WALK / 'stride_borders_sample.csv', encoding='utf-8') as f:
        borders = [(int(r['start']), int(r['end'])) for r in csv.DictReader(f) if r['foot'] == side]
    ff = [foot_flat_index(gyr, s, e, IMU_RATE_HZ) for s, e in borders]
    return [(ff[k], ff[k + 1]) for k in range(len(borders) - 1) if borders[k][1] == borders[k + 1][0]]


@pytest.mark.parametrize('side', ['left', 'right'])
def test_stride_length_from_foot_imu_against_markers(side: str) -> None:
    imu, mocap, names = _load_imu_foot()
    acc, gyr = imu.acc_m_s2[f'{side}_sensor'], imu.gyr_rad_s[f'{side}_sensor']
    assert acc.shape[0] / IMU_RATE_HZ == pytest.approx(mocap.shape[0] / MOCAP_RATE_HZ, abs=0.05)
    anchors = _stride_anchors(gyr, side)
    assert len(anchors) >= 25
    traj = foot_trajectory(acc, gyr, IMU_RATE_HZ)
    est = stride_lengths(traj.position_m, anchors)
    # reference: the foot markers at the same instants (the foot is flat: any foot point will do)
    foot = _foot_markers(mocap, names, side)
    ref = stride_lengths(foot, [(round(a / IMU_RATE_HZ * MOCAP_RATE_HZ), round(b / IMU_RATE_HZ * MOCAP_RATE_HZ))
                                for a, b in anchors])
    assert ref.mean() == pytest.approx(1.35, abs=0.1)       # normal adult walking stride
    err = est - ref
    # measured (2026-12): bias -2 cm, RMSE 4.6-4.8 cm (3 % of the stride), worst stride 10 cm
    assert abs(err.mean()) < 0.04
    assert np.sqrt(np.mean(err ** 2)) < 0.06
    assert np.abs(err).max() < 0.15
    # the same data without drift control ends hundreds of metres away (the thesis's problem)
    naive = foot_trajectory(acc, gyr, IMU_RATE_HZ, drift_control=False)
    assert np.linalg.norm(naive.position_m[-1, :2]) > 100.0
    # the corrected walk (2 x 20 m, there and back) ends within 10 m of its start
    assert np.linalg.norm(traj.position_m[-1, :2]) < 10.0
    assert np.abs(traj.position_m[:, 2]).max() < 0.3


def test_foot_flat_detector_finds_stance_on_real_data() -> None:
    imu, _, _ = _load_imu_foot()
    acc, gyr = imu.acc_m_s2['left_sensor'], imu.gyr_rad_s['left_sensor']
    still = detect_foot_flat(gyr, acc, IMU_RATE_HZ)
    # every listed mid-stance anchor is inside a detected foot-flat period
    anchors = _stride_anchors(gyr, 'left')
    assert all(still[a] for a, _ in anchors)
    # foot flat covers roughly a third of walking (stance ~60 % of the cycle, flat ~half of it)
    assert 0.2 < still.mean() < 0.5


def test_drift_figure_and_imu_csv_errors(tmp_path: Path) -> None:
    imu, mocap, names = _load_imu_foot()
    acc, gyr = imu.acc_m_s2['left_sensor'], imu.gyr_rad_s['left_sensor']
    n = 2000                                   # the first 10 s: standing, then walking
    good = foot_trajectory(acc[:n], gyr[:n], IMU_RATE_HZ)
    bad = foot_trajectory(acc[:n], gyr[:n], IMU_RATE_HZ, drift_control=False)
    foot = _foot_markers(mocap, names, 'left')
    ref = np.column_stack([np.interp(good.time_s, np.arange(mocap.shape[0]) / MOCAP_RATE_HZ, foot[:, i])
                           for i in range(3)])
    out = plot_drift(good.time_s, bad.position_m, good.position_m, ref, str(tmp_path / 'drift.png'))
    assert Path(out).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # after 10 s the plain integral is off by tens of metres, the corrected one by < 0.5 m
    walked = np.hypot(*(ref[-1, :2] - ref[0, :2]))
    assert abs(np.hypot(*bad.position_m[-1, :2]) - walked) > 10.0
    assert abs(np.hypot(*good.position_m[-1, :2]) - walked) < 0.5
    bad_csv = tmp_path / 'bad.csv'
    bad_csv.write_text('s,left\n,acc_x\n0,1\n')
    with pytest.raises(ValueError, match='acc_y'):
        read_imu_csv(str(bad_csv), 100.0)

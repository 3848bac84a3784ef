"""ADXL335 + Arduino ADC model, calibration and the accelerometer log reader."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from knee_mocap.accel import (
    STANDARD_GRAVITY_M_S2, AccelerometerLogError, AccelerometerParams, AdcParams, Adxl335Params,
    Calibration, calibrate_poses, calibrate_still, counts_to_m_s2, find_still_period,
    load_accelerometer_params, m_s2_to_counts, read_accelerometer_log, sniff_accelerometer_log,
    write_accelerometer_log)

from conftest import IMU_WALK

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'mocap_node.yaml'
G = STANDARD_GRAVITY_M_S2


def test_datasheet_arithmetic_ratiometric() -> None:
    # 3.3 V supply, AREF = 3.3 V: 300 mV/g * 3.3/3 = 330 mV/g; 1 LSB = 3.3/1024 V -> 102.4 counts/g
    p = AccelerometerParams()
    assert p.sensor.sensitivity_v_per_g == pytest.approx(0.330, abs=1e-12)
    assert p.counts_per_g == pytest.approx(102.4, abs=1e-9)
    assert p.zero_g_counts == pytest.approx(512.0, abs=1e-9)
    # 3.0 V supply on the default 5 V Arduino reference: 0.3 V/g / (5/1024) = 61.44 counts/g
    q = AccelerometerParams(sensor=Adxl335Params(supply_v=3.0), adc=AdcParams(adc_reference_v=5.0))
    assert q.counts_per_g == pytest.approx(61.44, abs=1e-9)
    assert q.zero_g_counts == pytest.approx(307.2, abs=1e-9)
    # ratiometric: with AREF tracking the supply the counts do not depend on the supply value
    r = AccelerometerParams(sensor=Adxl335Params(supply_v=3.6), adc=AdcParams(adc_reference_v=3.6))
    assert r.counts_per_g == pytest.approx(p.counts_per_g) and r.zero_g_counts == pytest.approx(512.0)


def test_counts_round_trip_within_one_lsb_and_clipping() -> None:
    p = AccelerometerParams()
    a = np.linspace(-2.9 * G, 2.9 * G, 3001)[:, None] * np.ones(3)
    c = m_s2_to_counts(a, p)
    assert c.dtype.kind == 'i' and c.min() >= 0 and c.max() <= 1023
    back = counts_to_m_s2(c, p)
    lsb = G / p.counts_per_g
    err = a - back
    # truncating ADC read back at the code centre: ±0.5 LSB
    assert np.abs(err).max() <= 0.5 * lsb + 1e-9
    # beyond ±3 g the sensor saturates
    sat = m_s2_to_counts(np.array([[5 * G, -5 * G, 0.0]]), p)
    assert counts_to_m_s2(sat, p)[0, 0] == pytest.approx(3 * G, abs=lsb)
    assert counts_to_m_s2(sat, p)[0, 1] == pytest.approx(-3 * G, abs=lsb)


def test_noise_matches_datasheet_density() -> None:
    p = AccelerometerParams()
    rng = np.random.default_rng(1)
    # scale the counts so noise is far above one LSB: 16-bit ADC
    fine = AccelerometerParams(adc=AdcParams(adc_bits=16))
    c = m_s2_to_counts(np.zeros((200_000, 3)), fine, rng=rng)
    std_g = c.std(axis=0) / fine.counts_per_g
    expected = np.array([150e-6, 150e-6, 300e-6]) * np.sqrt(50.0 * np.pi / 2)
    assert std_g == pytest.approx(expected, rel=0.05)
    assert p.sensor.noise_rms_g()[0] == pytest.approx(1.33e-3, abs=0.01e-3)


def test_calibrate_still_recovers_offsets() -> None:
    p = AccelerometerParams()
    true = Calibration(offset_counts=np.array([519.3, 505.8, 515.1]), counts_per_g=np.full(3, p.counts_per_g))
    rng = np.random.default_rng(2)
    still = m_s2_to_counts(np.tile([0.0, 0.0, G], (500, 1)), p, rng=rng, calibration=true)
    cal = calibrate_still(still, p, gravity_axis='+z')
    # quantisation + dithering by sensor noise (0.14 count rms): within 0.5 count
    assert cal.offset_counts == pytest.approx(true.offset_counts, abs=0.5)
    acc = cal.to_m_s2(still).mean(axis=0)
    assert acc == pytest.approx([0.0, 0.0, G], abs=0.05)
    with pytest.raises(ValueError, match='gravity_axis'):
        calibrate_still(still, p, gravity_axis='up')


def test_calibrate_six_poses_recovers_offset_and_scale() -> None:
    p = AccelerometerParams()
    # data sheet: sensitivity 270..330 mV/g, zero-g 1.35..1.65 V at 3 V: a unit at the corners
    true = Calibration(offset_counts=np.array([530.0, 495.0, 520.0]),
                       counts_per_g=p.counts_per_g * np.array([0.92, 1.08, 0.95]))
    rng = np.random.default_rng(3)
    poses = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                      [0.7071, 0.7071, 0], [0, -0.7071, 0.7071]]) * G
    means = np.array([m_s2_to_counts(np.tile(f, (400, 1)), p, rng=rng, calibration=true).mean(axis=0)
                      for f in poses])
    cal = calibrate_poses(means, p)
    assert cal.offset_counts == pytest.approx(true.offset_counts, abs=0.6)
    assert cal.counts_per_g == pytest.approx(true.counts_per_g, rel=0.01)
    nominal_err = np.abs(np.linalg.norm(counts_to_m_s2(means, p), axis=1) - G).max()
    cal_err = np.abs(np.linalg.norm(cal.to_m_s2(means), axis=1) - G).max()
    assert cal_err < 0.02 * G < nominal_err


def test_still_period_on_real_imu_recording() -> None:
    rows = np.loadtxt(IMU_WALK / 'imu_sample.csv', delimiter=',', skiprows=2, max_rows=2000)
    acc = rows[:, [1, 3, 5]]          # left foot acc_x, acc_y, acc_z, m/s²
    i0, i1 = find_still_period(acc, 204.8, window_s=0.5)
    assert i1 < 160                    # the recording starts standing for ~0.7 s
    assert np.linalg.norm(acc[i0:i1].mean(axis=0)) == pytest.approx(G, abs=0.25)
    with pytest.raises(ValueError, match='no still period'):
        find_still_period(np.random.default_rng(0).normal(0, 3, (500, 3)), 100.0)


def test_log_round_trip_counts_and_calibrated(tmp_path: Path) -> None:
    p = AccelerometerParams()
    t = np.arange(300) / 100.0
    rng = np.random.default_rng(4)
    f = np.column_stack([G * np.sin(t), np.zeros_like(t), G * np.cos(t)])
    counts = {'thigh': m_s2_to_counts(f, p, rng=rng), 'shank': m_s2_to_counts(-f, p, rng=rng)}
    path = write_accelerometer_log(tmp_path / 'acc.csv', t, counts, unit='counts', rate_hz=100.0, params=p)
    assert sniff_accelerometer_log(path.read_text()[:500])
    log = read_accelerometer_log(path)
    assert log.sensors == ('thigh', 'shank') and log.unit == 'counts' and log.rate_hz == 100.0
    assert np.array_equal(log.counts['thigh'], counts['thigh'])
    assert np.abs(log.acc_m_s2['thigh'] - f).max() < 1.5 * G / p.counts_per_g  # 0.5 LSB + noise

    path2 = write_accelerometer_log(tmp_path / 'acc_g.csv', t, {'shank': f / G}, unit='g')
    log2 = read_accelerometer_log(path2)
    assert log2.unit == 'g' and log2.counts is None
    assert log2.acc_m_s2['shank'] == pytest.approx(f, abs=1e-5 * G)
    assert log2.rate_hz == pytest.approx(100.0, rel=1e-6)


def test_log_header_parameters_are_used(tmp_path: Path) -> None:
    text = ('# unit: counts\n# supply_v: 3.0\n# adc_reference_v: 5.0\n'
            'time_ms,foot_x,foot_y,foot_z\n0,307,307,368\n10,307,307,369\n')
    path = tmp_path / 'arduino.csv'
    path.write_text(text)
    log = read_accelerometer_log(path)
    assert log.rate_hz == pytest.approx(100.0)
    # (368 + 0.5 - 307.2) / 61.44 counts/g = 0.998 g (code centre)
    assert log.acc_m_s2['foot'][0, 2] == pytest.approx((368.5 - 307.2) / 61.44 * G, rel=1e-9)


@pytest.mark.parametrize(('body', 'match'), [
    ('', 'empty'),
    ('# unit: counts\nt,a_x,a_y,a_z\n0,1,2,3\n', 'first column'),
    ('# unit: counts\ntime_s,a_x,a_y\n0,1,2\n', 'triples'),
    ('# unit: counts\ntime_s,a_x,a_q,a_z\n0,1,2,3\n', 'triple'),
    ('# unit: furlongs\ntime_s,a_x,a_y,a_z\n0,1,2,3\n1,1,2,3\n', 'furlongs'),
    ('time_s,a_x,a_y,a_z\n0,1,2,3\n1,1,2,3\n', 'no unit'),
    ('# unit: counts\ntime_s,a_x,a_y,a_z\n0,1,2,3\n1,1,x,3\n', 'line 4, column a_y'),
    ('# unit: counts\ntime_s,a_x,a_y,a_z\n0,1,2,3\n1,1,2\n', 'line 4'),
    ('# unit: counts\ntime_s,a_x,a_y,a_z\n0,1,2,3\n0,1,2,3\n', 'time not increasing'),
    ('# unit: counts\ntime_s,a_x,a_y,a_z\n0,1,2,3\n1,1,2,1024\n', 'a_z'),
    ('# unit: m/s^2\ntime_s,a_x,a_y,a_z\n0,1,2,nan\n1,1,2,3\n', 'not finite'),
    ('# unit: counts\n# supply_v: lots\ntime_s,a_x,a_y,a_z\n0,1,2,3\n1,1,2,3\n', 'supply_v'),
])
def test_log_errors_name_file_line_column(tmp_path: Path, body: str, match: str) -> None:
    path = tmp_path / 'bad.csv'
    path.write_text(body)
    with pytest.raises(AccelerometerLogError, match=match) as info:
        read_accelerometer_log(path)
    msg = str(info.value)
    assert str(path) in msg and '\n' not in msg


def test_yaml_parameters_load_and_reject_unknown(tmp_path: Path) -> None:
    p = load_accelerometer_params(CONFIG)
    assert p == AccelerometerParams()          # the shipped YAML holds the data-sheet defaults
    bad = tmp_path / 'bad.yaml'
    bad.write_text('mocap_node:\n  ros__parameters:\n    accel:\n      supply_volts: 3.3\n')
    with pytest.raises(AccelerometerLogError, match='supply_volts'):
        load_accelerometer_params(bad)
    bad.write_text('mocap_node:\n  ros__parameters:\n    accel:\n      adc_bits: 0\n')
    with pytest.raises(AccelerometerLogError, match='adc_bits'):
        load_accelerometer_params(bad)


def test_fuzzed_logs_raise_only_one_line_errors(tmp_path: Path) -> None:
    """200 mutated copies of a valid log: each reads or fails with a one-line ValueError."""
    p = AccelerometerParams()
    t = np.arange(50) / 100.0
    rng = np.random.default_rng(11)
    good = write_accelerometer_log(tmp_path / 'good.csv', t,
                                   {'thigh': m_s2_to_counts(np.tile([0, G, 0], (50, 1)), p, rng=rng)},
                                   unit='counts', rate_hz=100.0).read_bytes()
    alphabet = b'0123456789,.-#:\n\r xyzabc_\xff\x00'
    outcomes = {'ok': 0, 'error': 0}
    for k in range(200):
        data = bytearray(good)
        for _ in range(int(rng.integers(1, 8))):
            op = rng.integers(0, 4)
            i = int(rng.integers(0, len(data)))
            if op == 0:
                data[i] = alphabet[int(rng.integers(0, len(alphabet)))]
            elif op == 1:
                del data[i:i + int(rng.integers(1, 40))]
            elif op == 2:
                data[i:i] = bytes(rng.choice(list(alphabet), int(rng.integers(1, 10))).tolist())
            else:
                data = data[:i]                      # truncated
        path = tmp_path / f'fuzz_{k}.csv'
        path.write_bytes(bytes(data))
        try:
            log = read_accelerometer_log(path)
            assert all(np.all(np.isfinite(a)) for a in log.acc_m_s2.values())
            outcomes['ok'] += 1
        except AccelerometerLogError as exc:
            assert '\n' not in str(exc) and str(path) in str(exc)
            outcomes['error'] += 1
    assert outcomes['ok'] > 0 and outcomes['error'] > 0


def test_still_standing_calibration_removes_offsets_of_a_log(tmp_path: Path) -> None:
    from knee_mocap.accel import calibrate_log_still

    p = AccelerometerParams()
    rate = 100.0
    t = np.arange(0, 6, 1 / rate)
    # 1.5 s quiet standing (segment vertical: +1 g on y), then the segment swings +-25 deg
    theta = np.where(t < 1.5, 0.0, np.deg2rad(25) * np.sin(2 * np.pi * 0.9 * (t - 1.5)))
    f = G * np.column_stack([np.sin(theta), np.cos(theta), np.zeros_like(t)])
    # a unit whose zero-g outputs are off by +9, -7, +5 counts (0.09 g, 0.07 g, 0.05 g)
    true = Calibration(offset_counts=np.array([521.0, 505.0, 517.0]), counts_per_g=np.full(3, p.counts_per_g))
    counts = m_s2_to_counts(f, p, rng=np.random.default_rng(5), calibration=true)
    path = write_accelerometer_log(tmp_path / 'stand.csv', t, {'shank': counts}, unit='counts', rate_hz=rate)
    log = read_accelerometer_log(path)
    nominal_tilt = np.rad2deg(np.arctan2(log.acc_m_s2['shank'][:100, 0], log.acc_m_s2['shank'][:100, 1]).mean())
    fixed, cals = calibrate_log_still(log, gravity_axis='+y')
    assert cals['shank'].offset_counts == pytest.approx(true.offset_counts, abs=0.5)
    tilt = np.rad2deg(np.arctan2(fixed.acc_m_s2['shank'][:, 0], fixed.acc_m_s2['shank'][:, 1]))
    # uncalibrated, standing reads ~5 deg of tilt (9 counts / 102.4 counts/g); calibrated < 0.5 deg
    assert abs(nominal_tilt) > 4.0
    assert np.abs(tilt - np.rad2deg(theta)).max() < 1.5     # noise + 1 LSB over the whole swing
    assert abs(tilt[:100].mean()) < 0.5
    g_log = write_accelerometer_log(tmp_path / 'g.csv', t, {'shank': f / G}, unit='g')
    with pytest.raises(ValueError, match='counts log'):
        calibrate_log_still(read_accelerometer_log(g_log))

"""Serial accelerometer input over a real pseudo-terminal pair (os.openpty + pyserial)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from knee_mocap.accel import AccelerometerParams, counts_to_m_s2
from knee_mocap.imu import LiveKneeAngle
from knee_mocap.recording import load_recording
from knee_mocap.serial_input import (
    MILLIS_WRAP, SerialAccelerometer, SerialLineError, format_line, parse_line)
from knee_mocap.virtual_imu import virtual_accelerometer_log

from conftest import PIG_WALK


@pytest.fixture()
def pty_pair():
    master, slave = os.openpty()
    port = os.ttyname(slave)
    yield master, port
    os.close(master)
    os.close(slave)


def _write(fd: int, text: str) -> None:
    data = text.encode('ascii')
    while data:
        n = os.write(fd, data)
        data = data[n:]


def test_parse_line_converts_counts() -> None:
    p = AccelerometerParams()
    millis, counts, acc = parse_line('1234,512,512,614\r\n', ('foot',), p)
    assert millis == 1234 and counts['foot'].tolist() == [512, 512, 614]
    # (614 + 0.5 - 512) / 102.4 counts/g = 1.0 g on z
    assert acc['foot'][2] == pytest.approx(1.001 * 9.80665, rel=1e-3)
    for bad, match in (('1,2,3', 'fields'), ('1,2,x,4', 'integers'), ('1,2,3,1024', 'outside'),
                       ('-5,1,2,3', 'millis')):
        with pytest.raises(SerialLineError, match=match):
            parse_line(bad, ('foot',), p)


def test_reads_samples_through_a_pseudo_terminal_and_skips_bad_lines(pty_pair) -> None:
    master, port = pty_pair
    with SerialAccelerometer(port, sensors=('thigh', 'shank'), timeout_s=0.05) as dev:
        _write(master, '# ADXL335 x2 on A0..A5, 100 Hz\r\n')
        lines = [format_line(1000 + 10 * k, [[512, 512 + k, 614], [400, 500, 600 - k]]) for k in range(40)]
        # a partial line split across two writes, garbage and a wrong field count in between
        _write(master, ''.join(lines[:20]) + lines[20][:7])
        first = dev.read_samples(20)
        _write(master, lines[20][7:] + 'garbage\r\n1,2,3\r\n\r\n' + ''.join(lines[21:]))
        rest = dev.read_samples(20)
        samples = first + rest
        assert len(samples) == 40
        assert dev.bad_lines == 2 and 'fields' in dev.last_error
        t = np.array([s.t_s for s in samples])
        assert t == pytest.approx(1.0 + 0.01 * np.arange(40))
        assert [s.counts['thigh'][1] for s in samples] == [512 + k for k in range(40)]
        assert samples[5].acc_m_s2['shank'] == pytest.approx(
            counts_to_m_s2(np.array([[400, 500, 595]]))[0])


def test_millis_wraparound_and_backwards_time(pty_pair) -> None:
    master, port = pty_pair
    with SerialAccelerometer(port, sensors=('foot',), timeout_s=0.05) as dev:
        _write(master, format_line(MILLIS_WRAP - 10, [[1, 2, 3]]) + format_line(5, [[1, 2, 3]])
               + format_line(3, [[1, 2, 3]]) + format_line(15, [[1, 2, 3]]))
        s = dev.read_samples(3)
        assert [round(x.t_s - s[0].t_s, 3) for x in s] == [0.0, 0.015, 0.025]
        assert dev.bad_lines == 1 and 'backwards' in dev.last_error


def test_open_error_names_the_port(tmp_path: Path) -> None:
    with pytest.raises(OSError, match='no_such_tty'):
        SerialAccelerometer(str(tmp_path / 'no_such_tty'))


def test_live_knee_angle_from_streamed_virtual_accelerometers(pty_pair) -> None:
    """Virtual ADXL335 counts of the Vicon sample streamed over the pty, angle computed live."""
    from scipy.signal import sosfilt, sosfilt_zi

    from knee_mocap.filters import butter_sos

    master, port = pty_pair
    rec = load_recording(PIG_WALK)
    log = virtual_accelerometer_log(rec, sides=('left',), seed=2)
    th, sh = log.counts['left_thigh'], log.counts['left_shank']
    live = LiveKneeAngle(rec.rate_hz, cutoff_hz=2.0, order=2)
    out = []
    with SerialAccelerometer(port, sensors=('thigh', 'shank'), timeout_s=0.05) as dev:
        for k in range(0, rec.n_frames, 50):      # bursts of 50 lines: the pty buffer is ~4 KiB
            _write(master, ''.join(format_line(int(round(1000 * t)), [th[i], sh[i]])
                                   for i, t in zip(range(k, min(k + 50, rec.n_frames)), log.time_s[k:k + 50])))
            for s in dev.read_samples(min(50, rec.n_frames - k)):
                out.append(live.update(s.acc_m_s2['thigh'], s.acc_m_s2['shank']))
        assert dev.bad_lines == 0
    q = np.array([o[0] for o in out])
    assert q.size == rec.n_frames
    # identical to the same causal filter applied offline to the whole recording
    sos = butter_sos(rec.rate_hz, 2.0, 2)
    x = np.hstack([log.acc_m_s2['left_thigh'], log.acc_m_s2['left_shank']])
    y, _ = sosfilt(sos, x, axis=0, zi=sosfilt_zi(sos)[:, :, None] * x[0][None, None, :])
    q_off = np.arctan2(y[:, 0], y[:, 1]) - np.arctan2(y[:, 3], y[:, 4])
    assert np.abs(q - q_off).max() < 1e-9

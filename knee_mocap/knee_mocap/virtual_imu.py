"""Virtual ADXL335 accelerometers on the thigh and shank, computed from a marker recording.

No raw-ADC leg accelerometer recording is available (tests/data/PROVENANCE.md), so the
accelerometer knee-angle path is validated on accelerometers *derived* from the Vicon sample:

1. markers low-pass filtered (zero-phase Butterworth, :mod:`knee_mocap.filters`), Plug-in Gait
   joint centres and femur/tibia frames (:mod:`knee_mocap.pig`);
2. one sensor per segment at ``sensor_position_fraction`` of the way from the distal to the
   proximal joint centre (default 0.8: thigh sensor high on the thigh, shank sensor just below
   the knee, where the segment's own rotation adds least acceleration), its axes
   x = segment anterior, y = segment long axis (proximal), z = x × y (to the right);
3. specific force ``f = R^T (p'' + g up)`` (second derivative of the sensor position plus the
   reaction to gravity, in the sensor frame);
4. ADXL335 white noise (data-sheet density over the 50 Hz bandwidth), ±3 g clipping and 10-bit
   quantisation (:func:`knee_mocap.accel.m_s2_to_counts`, seeded), converted back to m/s²;
5. knee angle from the two sensors' gravity directions (:func:`knee_mocap.imu.accel_knee_angles`).

Pure module (no rclpy).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from knee_mocap import pig
from knee_mocap.accel import (
    STANDARD_GRAVITY_M_S2, AccelerometerLog, AccelerometerParams, counts_to_m_s2, m_s2_to_counts)
from knee_mocap.angles import available_sides, resolve_subject
from knee_mocap.filters import DEFAULT_CUTOFF_HZ, DEFAULT_ORDER, derivative, lowpass
from knee_mocap.imu import AccelKneeAngles, accel_knee_angles
from knee_mocap.recording import LabelDict, Recording
from knee_mocap.subject import SubjectMeasurements

SEGMENTS: tuple[str, str] = ('thigh', 'shank')

#: default low-pass of the accelerometer signals before the inclination (Hz).  Walking's
#: fundamental is ~0.9 Hz (stride 1.0-1.25 s, ANCHORS.md "Gait"); a lower cutoff removes more of
#: the movement acceleration but also flattens the knee's swing peak.
DEFAULT_IMU_CUTOFF_HZ: float = 2.0


@dataclass(frozen=True)
class VirtualImuConfig:
    """Where the virtual sensors sit and what they feel."""

    sensor_position_fraction: float = 0.8
    """0 = at the distal joint centre, 1 = at the proximal one (docs/accelerometers.md: placement)."""
    marker_cutoff_hz: float = DEFAULT_CUTOFF_HZ
    """Low-pass of the markers before the second derivative (Winter 2009: 6 Hz)."""
    marker_filter_order: int = DEFAULT_ORDER
    include_motion_acceleration: bool = True
    """False: the sensors feel gravity only (isolates noise, quantisation and frame errors)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.sensor_position_fraction <= 1.0:
            raise ValueError(f'sensor_position_fraction must be in [0, 1], got {self.sensor_position_fraction}')


def sensor_name(side: str, segment: str) -> str:
    """Log/sensor name of a virtual sensor, e.g. ``left_thigh``."""
    return f'{side}_{segment}'


def _up(rec: Recording) -> np.ndarray:
    up = np.zeros(3)
    up[rec.up_axis] = 1.0
    return up


def sensor_poses(rec: Recording, sides: tuple[str, ...] | None = None,
                 subject: SubjectMeasurements | None = None,
                 config: VirtualImuConfig = VirtualImuConfig()
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per virtual sensor: position ``(n, 3)`` m and orientation ``(n, 3, 3)`` (columns = sensor axes, lab frame)."""
    if sides is None:
        sides = available_sides(rec, 'pig')
    subj = resolve_subject(rec, subject)
    names = {'LASI', 'RASI'} | ({'SACR'} if 'SACR' in rec.markers else {'LPSI', 'RPSI'})
    for side in sides:
        names |= set(pig.required_markers(side))
    mk = LabelDict(path=rec.path)
    for name in names:
        mk[name] = lowpass(rec.markers[name], rec.rate_hz, config.marker_cutoff_hz, config.marker_filter_order)
    limb = pig.reconstruct(mk, subj, tuple(sides))
    frac = config.sensor_position_fraction
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for side in sides:
        for seg, frames, prox, dist in (('thigh', limb.femur[side], limb.hjc[side], limb.kjc[side]),
                                        ('shank', limb.tibia[side], limb.kjc[side], limb.ajc[side])):
            pos = dist + frac * (prox - dist)
            # PiG segment frames: x anterior, y to the left, z proximal -> sensor (x, y, z) = (x, z, -y)
            rot = np.stack([frames.x, frames.z, -frames.y], axis=2)
            out[sensor_name(side, seg)] = (pos, rot)
    return out


def virtual_specific_force(rec: Recording, sides: tuple[str, ...] | None = None,
                           subject: SubjectMeasurements | None = None,
                           config: VirtualImuConfig = VirtualImuConfig()) -> dict[str, np.ndarray]:
    """Ideal specific force (m/s², sensor frame) of each virtual sensor; NaN where markers are missing."""
    up = _up(rec)
    out: dict[str, np.ndarray] = {}
    for name, (pos, rot) in sensor_poses(rec, sides, subject, config).items():
        acc = derivative(derivative(pos, rec.rate_hz), rec.rate_hz) if config.include_motion_acceleration \
            else np.zeros_like(pos)
        f_lab = acc + STANDARD_GRAVITY_M_S2 * up
        out[name] = np.einsum('nij,ni->nj', rot, f_lab)
    return out


def virtual_accelerometer_log(rec: Recording, sides: tuple[str, ...] | None = None,
                              params: AccelerometerParams | None = None, seed: int = 0,
                              subject: SubjectMeasurements | None = None,
                              config: VirtualImuConfig = VirtualImuConfig()) -> AccelerometerLog:
    """ADXL335 + 10-bit ADC readings of the virtual sensors, as an :class:`AccelerometerLog` of counts.

    Frames where a marker is missing read mid-scale (0 g) and are reported in ``metadata['invalid_frames']``.
    """
    p = params or AccelerometerParams()
    rng = np.random.default_rng(seed)
    ideal = virtual_specific_force(rec, sides, subject, config)
    counts: dict[str, np.ndarray] = {}
    acc: dict[str, np.ndarray] = {}
    invalid = np.zeros(rec.n_frames, dtype=bool)
    for name, f in ideal.items():
        bad = ~np.all(np.isfinite(f), axis=1)
        invalid |= bad
        c = m_s2_to_counts(np.where(bad[:, None], 0.0, f), p, rng=rng)
        counts[name] = c
        acc[name] = counts_to_m_s2(c, p)
    meta = {'source': str(rec.path), 'seed': str(seed),
            'invalid_frames': ','.join(map(str, np.flatnonzero(invalid).tolist()))}
    return AccelerometerLog(path=Path(rec.path), rate_hz=rec.rate_hz, time_s=rec.time_s.copy(),
                            acc_m_s2=acc, unit='counts', counts=counts, params=p, metadata=meta)


def log_sides(log: AccelerometerLog, default_side: str = 'left') -> dict[str, tuple[str, str]]:
    """Side -> (thigh sensor, shank sensor) names found in a log.

    Accepts ``<side>_thigh``/``<side>_shank`` pairs, or a bare ``thigh``/``shank`` pair (assigned
    to ``default_side``).
    """
    out: dict[str, tuple[str, str]] = {}
    names = set(log.sensors)
    for side in ('left', 'right'):
        t, s = sensor_name(side, 'thigh'), sensor_name(side, 'shank')
        if t in names and s in names:
            out[side] = (t, s)
    if not out and {'thigh', 'shank'} <= names:
        out[default_side] = ('thigh', 'shank')
    return out


def imu_knee_angles(log: AccelerometerLog, cutoff_hz: float = DEFAULT_IMU_CUTOFF_HZ,
                    order: int = DEFAULT_ORDER, default_side: str = 'left') -> dict[str, AccelKneeAngles]:
    """Knee flexion and thigh inclination per side from a thigh + shank accelerometer log."""
    pairs = log_sides(log, default_side)
    if not pairs:
        raise ValueError(f'{log.path}: no thigh/shank accelerometer pair (sensors {list(log.sensors)}; '
                         f'expected thigh+shank or <side>_thigh+<side>_shank)')
    return {side: accel_knee_angles(log.time_s, log.acc_m_s2[t], log.acc_m_s2[s], log.rate_hz,
                                    cutoff_hz=cutoff_hz, order=order)
            for side, (t, s) in pairs.items()}

"""Accelerometer/IMU processing: inclination from gravity, knee angle, double integration with drift control.

The thesis (section 4.4) low-passed the ADXL335 signals with a forward-backward Butterworth filter
and integrated them twice; the displacement drifted and was judged unusable.  This module does the
same, plus the usual cures:

* **Inclination from gravity.**  A still (or slowly moving) sensor measures the specific force
  ``f = R^T (a - g)``, whose low-frequency part is the reaction to gravity.  With the sensor ``y``
  axis along the segment's long axis (proximal) and ``x`` anterior in the sagittal plane, a segment
  tilted forward by ``theta`` (distal end forward) reads ``f ≈ g (sin theta, cos theta)``, so
  ``theta = atan2(f_x, f_y)`` after a zero-phase Butterworth low-pass (scipy.signal, via
  :func:`knee_mocap.filters.lowpass`, as the thesis filtered forward then backward).
* **Knee flexion** from a thigh and a shank sensor: ``flexion = theta_thigh - theta_shank``
  (0 = straight leg, + flexion, CONTRACT.md).
* **Double integration with drift control**: the velocity is reset to zero while the foot is flat
  (zero-velocity update, ZUPT), the velocity drift between two foot-flat periods is removed as a
  linear trend (forward-backward / "de-drifting" integration), and the vertical position is
  detrended per cycle (level walking: the foot is back on the floor at each foot-flat).
  Orientation for a foot IMU comes from the gyroscope (scipy.spatial.transform.Rotation), with the
  tilt re-aligned to gravity at every foot-flat.

Pure module (no rclpy).  Units: m/s², rad/s, rad, m, s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation

from knee_mocap.accel import STANDARD_GRAVITY_M_S2
from knee_mocap.filters import lowpass

#: gravity vector in the gravity-aligned world frame used here (z up), m/s².
GRAVITY_WORLD_M_S2: np.ndarray = np.array([0.0, 0.0, -STANDARD_GRAVITY_M_S2])


def segment_inclination(acc_sensor_m_s2: np.ndarray, rate_hz: float, cutoff_hz: float = 2.0,
                        order: int = 4, long_axis: int = 1, anterior_axis: int = 0) -> np.ndarray:
    """Sagittal inclination of a segment from the gravity part of its accelerometer, rad.

    ``acc_sensor_m_s2`` is ``(n, 3)`` specific force in the sensor frame; ``long_axis`` is the sensor
    axis pointing proximally along the segment, ``anterior_axis`` the one pointing forward.  Positive
    = distal end forward of the proximal end (thigh: hip flexion; CONTRACT.md thigh inclination).
    """
    f = lowpass(acc_sensor_m_s2, rate_hz, cutoff_hz, order)
    return np.arctan2(f[:, anterior_axis], f[:, long_axis])


def knee_flexion_from_inclinations(thigh_rad: np.ndarray, shank_rad: np.ndarray) -> np.ndarray:
    """Knee flexion (rad, + flexion) from the thigh and shank inclinations (+ distal end forward)."""
    return np.asarray(thigh_rad, dtype=float) - np.asarray(shank_rad, dtype=float)


@dataclass
class AccelKneeAngles:
    """Knee angles from a thigh and a shank accelerometer (one side)."""

    time_s: np.ndarray
    rate_hz: float
    flexion_rad: np.ndarray
    flexion_rate_rad_s: np.ndarray
    thigh_inclination_rad: np.ndarray
    thigh_rate_rad_s: np.ndarray
    shank_inclination_rad: np.ndarray


def accel_knee_angles(time_s: np.ndarray, thigh_acc_m_s2: np.ndarray, shank_acc_m_s2: np.ndarray,
                      rate_hz: float, cutoff_hz: float = 2.0, order: int = 4,
                      long_axis: int = 1, anterior_axis: int = 0) -> AccelKneeAngles:
    """Knee flexion and thigh inclination from two accelerometers (gravity only, no gyroscope)."""
    th = segment_inclination(thigh_acc_m_s2, rate_hz, cutoff_hz, order, long_axis, anterior_axis)
    sh = segment_inclination(shank_acc_m_s2, rate_hz, cutoff_hz, order, long_axis, anterior_axis)
    q = knee_flexion_from_inclinations(th, sh)
    dt = 1.0 / rate_hz
    return AccelKneeAngles(time_s=np.asarray(time_s, dtype=float), rate_hz=rate_hz, flexion_rad=q,
                           flexion_rate_rad_s=np.gradient(q, dt), thigh_inclination_rad=th,
                           thigh_rate_rad_s=np.gradient(th, dt), shank_inclination_rad=sh)


# ------------------------------------------------------------------------------ integration
def integrate_naive(acc_m_s2: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Plain double integration (trapezoid) from rest at the origin: velocity, position."""
    dt = 1.0 / rate_hz
    v = cumulative_trapezoid(acc_m_s2, dx=dt, axis=0, initial=0.0)
    p = cumulative_trapezoid(v, dx=dt, axis=0, initial=0.0)
    return v, p


def stationary_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in ``mask`` as ``(start, stop)`` (stop exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def integrate_with_drift_control(acc_m_s2: np.ndarray, rate_hz: float, stationary: np.ndarray,
                                 level_axes: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Double integration with zero-velocity updates and per-cycle detrending.

    ``acc_m_s2`` ``(n, k)``: acceleration in a non-rotating frame with gravity removed.
    ``stationary`` ``(n,)`` bool: samples where the sensor is known to be at rest (foot flat).
    Velocity is zero on stationary samples; between two rest periods the velocity drift is removed
    as a linear trend so that the velocity is zero at both ends.  For each ``level_axes`` axis the
    position is also detrended linearly between rest periods, so it returns to the level of the
    previous rest (level walking; e.g. the vertical axis).  Before the first and after the last rest
    period the velocity is only reset at the one known end.
    """
    a = np.asarray(acc_m_s2, dtype=float)
    n = a.shape[0]
    dt = 1.0 / rate_hz
    still = np.asarray(stationary, dtype=bool)
    if still.shape != (n,):
        raise ValueError(f'stationary mask must have shape ({n},), got {still.shape}')
    runs = stationary_runs(still)
    if not runs:
        raise ValueError('no stationary samples: zero-velocity update impossible')
    v = np.zeros_like(a)
    # moving intervals: between rest runs, plus the open ends
    bounds = [(0, runs[0][0], 'end')] + [(runs[k][1] - 1, runs[k + 1][0], 'both')
                                          for k in range(len(runs) - 1)] + [(runs[-1][1] - 1, n - 1, 'start')]
    for i0, i1, kind in bounds:
        if i1 <= i0:
            continue
        seg = cumulative_trapezoid(a[i0:i1 + 1], dx=dt, axis=0, initial=0.0)
        if kind == 'both':
            ramp = np.linspace(0.0, 1.0, i1 - i0 + 1)[:, None] * seg[-1]
            seg = seg - ramp
        elif kind == 'end':       # unknown start: integrate backwards from the rest at i1
            seg = seg - seg[-1]
        v[i0:i1 + 1] = seg
    v[still] = 0.0
    p = cumulative_trapezoid(v, dx=dt, axis=0, initial=0.0)
    for ax in level_axes:
        for k in range(len(runs) - 1):
            i0, i1 = runs[k][1] - 1, runs[k + 1][0]
            if i1 <= i0:
                continue
            drift = p[i1, ax] - p[i0, ax]
            p[i0:i1 + 1, ax] -= np.linspace(0.0, 1.0, i1 - i0 + 1) * drift
            p[i1 + 1:, ax] -= drift
    return v, p


def detect_foot_flat(gyr_rad_s: np.ndarray, acc_m_s2: np.ndarray, rate_hz: float,
                     gyr_threshold_rad_s: float = 0.3, acc_tolerance_m_s2: float = 1.5,
                     window_s: float = 0.05) -> np.ndarray:
    """Foot-flat (zero-velocity) samples: small angular rate and a specific force near 1 g.

    Both norms are averaged over ``window_s`` (moving mean).  Thresholds are typical of shoe-mounted
    IMU ZUPT detectors (angular-rate energy detectors of Skog et al. 2010).
    """
    w = max(1, int(round(window_s * rate_hz)))
    gn = uniform_filter1d(np.linalg.norm(gyr_rad_s, axis=1), w)
    an = uniform_filter1d(np.linalg.norm(acc_m_s2, axis=1), w)
    return (gn < gyr_threshold_rad_s) & (np.abs(an - STANDARD_GRAVITY_M_S2) < acc_tolerance_m_s2)


def tilt_alignment(acc_m_s2: np.ndarray, heading: Rotation | None = None) -> Rotation:
    """Sensor-to-world rotation whose world z is opposite to gravity for a sensor at rest.

    ``acc_m_s2`` is the mean specific force (3,) of a still period.  ``heading`` (optional) is a
    previous orientation whose yaw is kept (only the tilt is corrected).
    """
    f = np.asarray(acc_m_s2, dtype=float)
    if heading is None:
        rot, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [f])
        return rot
    up_est = heading.apply(f)
    corr, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [up_est])
    return corr * heading


def strapdown_orientation(gyr_rad_s: np.ndarray, rate_hz: float, initial: Rotation,
                          acc_m_s2: np.ndarray | None = None, stationary: np.ndarray | None = None
                          ) -> Rotation:
    """Integrate body angular rate into sensor-to-world orientations (one per sample).

    With ``acc_m_s2`` and ``stationary`` the tilt is re-aligned to gravity at the end of each rest
    period (yaw kept), which bounds the gyroscope drift to one stride.
    """
    n = gyr_rad_s.shape[0]
    dt = 1.0 / rate_hz
    steps = Rotation.from_rotvec(0.5 * (gyr_rad_s[:-1] + gyr_rad_s[1:]) * dt)
    quats = np.empty((n, 4))
    r = initial
    quats[0] = r.as_quat()
    realign: set[int] = set()
    if acc_m_s2 is not None and stationary is not None:
        realign = {stop - 1 for _, stop in stationary_runs(stationary)}
    for k in range(1, n):
        if (k - 1) in realign:
            assert acc_m_s2 is not None         # realign is only filled when acc_m_s2 is given
            s0 = max(0, k - 1 - int(0.05 * rate_hz))
            r = tilt_alignment(acc_m_s2[s0:k].mean(axis=0), heading=r)
        r = r * steps[k - 1]
        quats[k] = r.as_quat()
    return Rotation.from_quat(quats)


@dataclass
class FootTrajectory:
    """Foot sensor trajectory in a gravity-aligned world frame (z up, heading of the first rest)."""

    time_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    stationary: np.ndarray


def foot_trajectory(acc_m_s2: np.ndarray, gyr_rad_s: np.ndarray, rate_hz: float,
                    stationary: np.ndarray | None = None, drift_control: bool = True,
                    gyro_bias_rad_s: np.ndarray | None = None) -> FootTrajectory:
    """Foot IMU -> position by strapdown integration.

    ``drift_control=True``: ZUPT at foot-flat, linear velocity de-drifting between foot-flats, tilt
    re-alignment at each foot-flat and per-cycle detrend of the vertical position.
    ``drift_control=False``: the thesis's plain double integration (orientation from the gyroscope
    alone, no resets) for comparison.
    """
    acc = np.asarray(acc_m_s2, dtype=float)
    gyr = np.asarray(gyr_rad_s, dtype=float)
    if acc.shape != gyr.shape or acc.ndim != 2 or acc.shape[1] != 3:
        raise ValueError(f'acc and gyr must both be (n, 3); got {acc.shape} and {gyr.shape}')
    still = detect_foot_flat(gyr, acc, rate_hz) if stationary is None else np.asarray(stationary, bool)
    runs = stationary_runs(still)
    if not runs:
        raise ValueError('no foot-flat period found: cannot align to gravity')
    first = runs[0]
    if gyro_bias_rad_s is None:
        gyro_bias_rad_s = gyr[first[0]:first[1]].mean(axis=0)
    g = gyr - gyro_bias_rad_s
    r0 = tilt_alignment(acc[first[0]:first[1]].mean(axis=0))
    if drift_control:
        rot = strapdown_orientation(g, rate_hz, r0, acc, still)
    else:
        rot = strapdown_orientation(g, rate_hz, r0)
    a_world = rot.apply(acc) + GRAVITY_WORLD_M_S2
    t = np.arange(acc.shape[0]) / rate_hz
    if drift_control:
        v, p = integrate_with_drift_control(a_world, rate_hz, still, level_axes=(2,))
    else:
        a_world[:first[1]] = 0.0      # the same known rest at the start, nothing more
        v, p = integrate_naive(a_world, rate_hz)
    return FootTrajectory(time_s=t, position_m=p, velocity_m_s=v, stationary=still)


def foot_flat_index(gyr_rad_s: np.ndarray, start: int, stop: int, rate_hz: float,
                    window_s: float = 0.1) -> int:
    """Sample of least angular-rate energy in ``[start, stop)`` (mid-stance, the ZUPT anchor)."""
    w = max(1, int(round(window_s * rate_hz)))
    e = uniform_filter1d(np.linalg.norm(gyr_rad_s, axis=1), w)[start:stop]
    if e.size == 0:
        raise ValueError(f'empty stride [{start}, {stop})')
    return int(start + np.argmin(e))


def stride_lengths(position_m: np.ndarray, anchors: list[tuple[int, int]]) -> np.ndarray:
    """Horizontal (x, y) distance between the positions at each ``(i0, i1)`` pair of anchors, m."""
    p = np.asarray(position_m, dtype=float)
    return np.array([float(np.hypot(*(p[i1, :2] - p[i0, :2]))) for i0, i1 in anchors])


class LiveKneeAngle:
    """Causal knee angle for live input: per-sample Butterworth low-pass with state (scipy.signal).

    The offline path filters forward-backward (zero phase); live samples can only be filtered
    forward, which delays the angle by roughly the filter's group delay (~0.1 s for 2 Hz, 2nd order).
    """

    def __init__(self, rate_hz: float, cutoff_hz: float = 2.0, order: int = 2,
                 long_axis: int = 1, anterior_axis: int = 0) -> None:
        from scipy.signal import sosfilt_zi

        from knee_mocap.filters import butter_sos

        self.rate_hz = float(rate_hz)
        self._sos = butter_sos(rate_hz, cutoff_hz, order)
        self._zi_unit = sosfilt_zi(self._sos)            # (sections, 2) for a unit step
        self._zi: np.ndarray | None = None
        self._long, self._ant = long_axis, anterior_axis
        self._last: tuple[float, float] | None = None

    def update(self, thigh_m_s2: np.ndarray, shank_m_s2: np.ndarray
               ) -> tuple[float, float, float, float]:
        """One sample of both sensors -> (flexion, thigh inclination, flexion rate, thigh rate)."""
        from scipy.signal import sosfilt

        x = np.concatenate([np.asarray(thigh_m_s2, float), np.asarray(shank_m_s2, float)])
        if self._zi is None:                             # start in steady state at the first sample
            self._zi = self._zi_unit[:, :, None] * x[None, None, :]
        y, self._zi = sosfilt(self._sos, x[None, :], axis=0, zi=self._zi)
        f = y[0]
        thigh = float(np.arctan2(f[self._ant], f[self._long]))
        shank = float(np.arctan2(f[3 + self._ant], f[3 + self._long]))
        q = thigh - shank
        if self._last is None:
            rates = (0.0, 0.0)
        else:
            rates = ((q - self._last[0]) * self.rate_hz, (thigh - self._last[1]) * self.rate_hz)
        self._last = (q, thigh)
        return q, thigh, rates[0], rates[1]


# ------------------------------------------------------------------ foot-IMU sample and validation
@dataclass
class ImuRecording:
    """Accelerometer (m/s²) and gyroscope (rad/s) per sensor, sensor frames, one rate."""

    path: str
    rate_hz: float
    acc_m_s2: dict[str, np.ndarray]
    gyr_rad_s: dict[str, np.ndarray]


def read_imu_csv(path: str, rate_hz: float, gyro_unit: str = 'deg/s') -> ImuRecording:
    """Read an IMU CSV with two header rows (sensor names, then ``acc_x..gyr_z`` axis names).

    This is the layout of the gaitmap example data (``imu-foot-walk/imu_sample.csv``): the first
    column is the sample index, accelerations in m/s², angular rates in ``gyro_unit`` (the gaitmap
    sample is in deg/s: swing peaks reach ~330, which is impossible in rad/s).
    """
    import csv as _csv

    if gyro_unit not in ('deg/s', 'rad/s'):
        raise ValueError(f"gyro_unit must be 'deg/s' or 'rad/s', got {gyro_unit!r}")
    with open(path, encoding='utf-8') as fh:
        reader = _csv.reader(fh)
        try:
            sensors = next(reader)
            axes = next(reader)
        except StopIteration:
            raise ValueError(f'{path}: needs two header rows (sensor, axis)') from None
    if len(sensors) != len(axes):
        raise ValueError(f'{path}: header rows have {len(sensors)} and {len(axes)} columns')
    try:
        data = np.loadtxt(path, delimiter=',', skiprows=2, ndmin=2)
    except ValueError as exc:
        raise ValueError(f'{path}: bad numeric data ({" ".join(str(exc).split())})') from None
    scale = np.pi / 180.0 if gyro_unit == 'deg/s' else 1.0
    acc: dict[str, np.ndarray] = {}
    gyr: dict[str, np.ndarray] = {}
    for name in dict.fromkeys(sensors[1:]):
        idx = {a: k for k, (s, a) in enumerate(zip(sensors, axes)) if s == name}
        try:
            acc[name] = data[:, [idx['acc_x'], idx['acc_y'], idx['acc_z']]]
            gyr[name] = data[:, [idx['gyr_x'], idx['gyr_y'], idx['gyr_z']]] * scale
        except KeyError as exc:
            raise ValueError(f'{path}: sensor {name!r} has no column {exc.args[0]}') from None
    return ImuRecording(path=str(path), rate_hz=float(rate_hz), acc_m_s2=acc, gyr_rad_s=gyr)


def plot_drift(time_s: np.ndarray, naive_m: np.ndarray, corrected_m: np.ndarray,
               reference_m: np.ndarray | None, out_png: str, title: str = '') -> str:
    """One figure: horizontal distance from the start by plain double integration, with drift
    control, and from the markers (the thesis's problem and its cure).  Returns the file name."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)

    def dist(p: np.ndarray) -> np.ndarray:
        return np.hypot(p[:, 0] - p[0, 0], p[:, 1] - p[0, 1])

    ax.plot(time_s, dist(naive_m), color='tab:red', label='double integration, no correction')
    ax.plot(time_s, dist(corrected_m), color='tab:blue', lw=2,
            label='with ZUPT at foot-flat, de-drifting, tilt reset, per-cycle detrend')
    if reference_m is not None:
        ax.plot(time_s, dist(reference_m), color='k', ls='--', label='optical markers (reference)')
    ax.set_yscale('symlog', linthresh=30.0)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('horizontal distance from start (m)')
    ax.set_title(title or 'Foot displacement from an accelerometer + gyroscope')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)
    return out_png

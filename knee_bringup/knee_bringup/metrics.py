"""Gait-cycle metrics: cycle windows from events, per-cycle RMSE / peak error, time normalisation.

A gait cycle runs from one heel strike of a side to the next heel strike of the same side
(0 % .. 100 %), the convention of the normative knee-angle curve in
``docs/anchors.md`` (Schwartz et al. 2008).  Errors are *simulated − measured*.

Pure numpy; no rclpy.  Angles are passed in whatever unit the caller uses (the report uses degrees,
the unit of the run directory's ``_deg`` columns) and come back in that unit.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from knee_mocap.events import GaitEvent, full_cycles
from knee_mocap.events import normalise_cycles as _mocap_normalise_cycles
from knee_orthosis_ctrl.run_summary import cycles_mask

from knee_bringup.runfiles import (INVERSE_DYNAMICS_KNEE_MOMENT, LOADS, MODEL_KNEE_MOMENT, RECORDED_KNEE,
                                   REFERENCE_KNEE, SIMULATED_KNEE, RunData)

#: The two knee errors of a run, each under one name in every output (``knee launch``, ``knee
#: demo``, ``knee report``, summary.json): against the reference the controller tracked (the
#: recording within the range-of-motion limits: what the controller is judged by, summary.json
#: ``knee_rmse_deg``) and against the recording itself (``knee_rmse_vs_recording_deg``; larger
#: wherever the limits clipped the reference).  Keys ending ``_vs_recording_deg`` are the latter.
VS_REFERENCE = 'vs tracked reference'
VS_RECORDING = 'vs recording'
RMSE_VS_REFERENCE_KEY = 'knee_rmse_deg'
RMSE_VS_RECORDING_KEY = 'knee_rmse_vs_recording_deg'
PEAK_VS_REFERENCE_KEY = 'knee_max_abs_error_deg'
#: label -> summary.json key of the headline numbers, in the order they are printed.
KNEE_ERROR_ROWS: tuple[tuple[str, str], ...] = (
    (f'knee RMSE {VS_REFERENCE}', RMSE_VS_REFERENCE_KEY),
    (f'knee RMSE {VS_RECORDING}', RMSE_VS_RECORDING_KEY),
    (f'knee peak |error| {VS_REFERENCE}', PEAK_VS_REFERENCE_KEY),
)

#: default number of points of a time-normalised cycle (0, 1, ..., 100 %).
NORMALISED_POINTS = 101

#: loading response: the first double support, 0-12 % of the gait cycle (Perry & Burnfield 2010),
#: where a knee the orthosis cannot hold sags.
LOADING_RESPONSE_PCT: tuple[float, float] = (0.0, 12.0)

#: Schwartz et al. 2008 normative knee flexion over the gait cycle (ANCHORS.md "Gait"):
#: percent of cycle -> degrees.  Shown as a reference in the time-normalised plots.
NORMATIVE_KNEE_FLEXION_PCT: tuple[float, ...] = (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
NORMATIVE_KNEE_FLEXION_DEG: tuple[float, ...] = (
    5.5, 18.9, 16.9, 10.8, 6.8, 11.6, 34.1, 59.4, 50.8, 19.0, 5.2)


@dataclass(frozen=True)
class CycleError:
    """Tracking error of one gait cycle ``[t0_s, t1_s)``."""

    index: int
    t0_s: float
    t1_s: float
    samples: int
    rmse: float
    peak_abs_error: float
    peak_time_s: float
    mean_error: float

    @property
    def duration_s(self) -> float:
        """Cycle (stride) duration, s."""
        return self.t1_s - self.t0_s


def gait_cycles(heel_strikes_s: Sequence[float], t_min: float = -np.inf,
                t_max: float = np.inf) -> list[tuple[float, float]]:
    """Cycles ``(t0, t1)`` between consecutive heel strikes that lie within ``[t_min, t_max]``.

    The pairing is ``knee_mocap.events.full_cycles``; heel strikes closer than 1 ms are merged
    first (a duplicated event, not a cycle).
    """
    hs = np.sort(np.asarray(heel_strikes_s, dtype=float))
    if hs.size and not np.all(np.isfinite(hs)):
        raise ValueError('heel strike times: not finite')
    kept: list[float] = []
    for t in hs:
        if not kept or t - kept[-1] > 1e-3:
            kept.append(float(t))
    cycles = full_cycles([GaitEvent('left', 'heel_strike', t) for t in kept], 'left')
    return [(a, b) for a, b in cycles if a >= t_min and b <= t_max]


def _check_series(time_s: np.ndarray, *values: np.ndarray) -> None:
    if time_s.ndim != 1 or time_s.size < 2:
        raise ValueError(f'time: expected a 1-D array of at least 2 samples, got {time_s.shape}')
    for v in values:
        if v.shape != time_s.shape:
            raise ValueError(f'series of shape {v.shape} does not match time {time_s.shape}')


def rmse(error: np.ndarray) -> float:
    """Root-mean-square of ``error`` (same unit)."""
    e = np.asarray(error, dtype=float)
    if e.size == 0:
        raise ValueError('rmse of no samples')
    return float(np.sqrt(np.mean(e * e)))


def cycle_errors(time_s: np.ndarray, measured: np.ndarray, simulated: np.ndarray,
                 cycles: Sequence[tuple[float, float]]) -> list[CycleError]:
    """Per-cycle RMSE, peak absolute error and mean (bias) of ``simulated - measured``.

    A cycle takes the samples with ``t0 <= t < t1`` (so consecutive cycles share none) where both
    series are finite (a graph run has no reference before the first reference message); with a
    uniform sample rate the RMSE is the time-RMS over the cycle.
    """
    t = np.asarray(time_s, dtype=float)
    m = np.asarray(measured, dtype=float)
    s = np.asarray(simulated, dtype=float)
    _check_series(t, m, s)
    out: list[CycleError] = []
    for i, (t0, t1) in enumerate(cycles):
        sel = (t >= t0) & (t < t1) & np.isfinite(m) & np.isfinite(s)
        if sel.sum() < 2:
            raise ValueError(f'cycle {i} [{t0:.3f}, {t1:.3f}) s holds fewer than 2 samples')
        err = s[sel] - m[sel]
        k = int(np.argmax(np.abs(err)))
        out.append(CycleError(index=i, t0_s=float(t0), t1_s=float(t1), samples=int(sel.sum()),
                              rmse=rmse(err), peak_abs_error=float(abs(err[k])),
                              peak_time_s=float(t[sel][k]), mean_error=float(np.mean(err))))
    return out


def time_normalise(time_s: np.ndarray, values: np.ndarray, t0: float, t1: float,
                   points: int = NORMALISED_POINTS) -> np.ndarray:
    """``values`` resampled (linear interpolation) at ``points`` equal steps from ``t0`` to ``t1``.

    The window must lie inside the sampled time range and the values be finite there (the
    resampling is ``knee_mocap.events.normalise_cycles``, shared with the mocap package).
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    _check_series(t, v)
    if not t1 > t0:
        raise ValueError(f'cycle window [{t0}, {t1}] s is empty')
    if t0 < t[0] - 1e-9 or t1 > t[-1] + 1e-9:
        raise ValueError(
            f'cycle window [{t0:.3f}, {t1:.3f}] s outside the data [{t[0]:.3f}, {t[-1]:.3f}] s')
    if points < 2:
        raise ValueError(f'points: {points}, need at least 2')
    out = _mocap_normalise_cycles(t, v, [(t0, t1)], n_points=points)[0]
    if not np.all(np.isfinite(out)):
        raise ValueError(f'cycle window [{t0:.3f}, {t1:.3f}] s holds non-finite values')
    return out


@dataclass(frozen=True)
class NormalisedCycles:
    """A quantity over the gait cycle: every cycle resampled to ``percent``, with mean and SD."""

    percent: np.ndarray
    cycles: np.ndarray  # (n_cycles, points)

    @property
    def mean(self) -> np.ndarray:
        """Mean over cycles at each percent of the cycle."""
        return self.cycles.mean(axis=0)

    @property
    def sd(self) -> np.ndarray:
        """Sample standard deviation over cycles (ddof = 1; zeros for a single cycle)."""
        if self.cycles.shape[0] < 2:
            return np.zeros(self.cycles.shape[1])
        return self.cycles.std(axis=0, ddof=1)


def normalise_cycles(time_s: np.ndarray, values: np.ndarray,
                     cycles: Sequence[tuple[float, float]],
                     points: int = NORMALISED_POINTS,
                     skip_non_finite: bool = False) -> NormalisedCycles:
    """Every cycle of ``values`` time-normalised to 0..100 % (see :func:`time_normalise`).

    With ``skip_non_finite`` a cycle holding NaN is left out instead of raising (ValueError if
    then no cycle is left).
    """
    if not cycles:
        raise ValueError('no gait cycles to normalise')
    rows = []
    v = np.asarray(values, dtype=float)
    t = np.asarray(time_s, dtype=float)
    for t0, t1 in cycles:
        if skip_non_finite and not np.all(np.isfinite(v[(t >= t0 - 1e-9) & (t <= t1 + 1e-9)])):
            continue
        rows.append(time_normalise(t, v, t0, t1, points))
    if not rows:
        raise ValueError('no gait cycle with finite values to normalise')
    return NormalisedCycles(percent=np.linspace(0.0, 100.0, points), cycles=np.vstack(rows))


def cycle_peaks(time_s: np.ndarray, values: np.ndarray,
                cycles: Sequence[tuple[float, float]]) -> np.ndarray:
    """Peak of ``|values|`` within each cycle ``[t0, t1)`` (same unit), over the finite samples;
    NaN for a cycle without any."""
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    _check_series(t, v)
    peaks = []
    for t0, t1 in cycles:
        sel = (t >= t0) & (t < t1)
        if not sel.any():
            raise ValueError(f'cycle [{t0:.3f}, {t1:.3f}) s holds no samples')
        finite = v[sel][np.isfinite(v[sel])]
        peaks.append(float(np.max(np.abs(finite))) if finite.size else float('nan'))
    return np.asarray(peaks)


@dataclass(frozen=True)
class RunAnalysis:
    """What the report derives from one run: its cycles, knee errors, curves and load peaks.

    ``cycles_from_events`` is False when the run's side has fewer than two heel strikes inside the
    run; the whole run is then analysed as one window (and the normalised curves span the run).
    ``normalised`` and ``load_peaks`` hold the knee angles and every load column the run has
    with finite values (cycles holding NaN are left out of the curves); ``normalised`` also the
    model's and the inverse dynamics' knee moments where the run compares them
    (:func:`model_knee_moment_nm_per_kg`).
    """

    run: RunData
    cycles: list[tuple[float, float]]
    cycles_from_events: bool
    errors: list[CycleError]
    normalised: dict[str, NormalisedCycles] = field(default_factory=dict)
    load_peaks: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def has_knee_moment(self) -> bool:
        """Whether the run compares the plant's knee moment with inverse dynamics (curves of
        both in :attr:`normalised`)."""
        return (MODEL_KNEE_MOMENT.column in self.normalised
                and INVERSE_DYNAMICS_KNEE_MOMENT.column in self.normalised)

    @property
    def measured_column(self) -> str:
        """Column of the measured knee angle (see :attr:`RunData.measured_column`)."""
        return self.run.measured_column

    @property
    def has_drive(self) -> bool:
        """Whether the run's summary compares its motor with the drive's ratings (an orthosis run
        with summary.json ``drive``) and the run has the motor's columns."""
        return (isinstance(self.run.summary.get('drive'), dict) and self.run.has('motor_torque_nm')
                and self.run.has('motor_speed_rad_s'))

    def loading_response_sag(self) -> tuple[float, float] | None:
        """The largest excess flexion of the mean simulated knee over the mean measured one in
        loading response (:data:`LOADING_RESPONSE_PCT`): ``(degrees, percent of the cycle)``;
        ``None`` without both curves or where they are undefined there."""
        sim, meas = self.normalised.get(SIMULATED_KNEE.column), self.normalised.get(self.measured_column)
        if sim is None or meas is None:
            return None
        lo, hi = LOADING_RESPONSE_PCT
        inside = (sim.percent >= lo) & (sim.percent <= hi)
        excess = (sim.mean - meas.mean)[inside]
        if not np.isfinite(excess).any():
            return None
        i = int(np.nanargmax(excess))
        return float(excess[i]), float(sim.percent[inside][i])

    @property
    def knee_error(self) -> np.ndarray:
        """Simulated − measured knee flexion (deg) at every sample (NaN where either is)."""
        return self.run.column(SIMULATED_KNEE.column) - self.run.column(self.measured_column)

    @property
    def tracking_error(self) -> np.ndarray:
        """Simulated − the reference the controller tracked (deg; equals :attr:`knee_error` when
        the run has no separate recording)."""
        return self.run.column(SIMULATED_KNEE.column) - self.run.column(REFERENCE_KNEE.column)

    @property
    def overall_rmse(self) -> float:
        """Knee RMSE over the whole run (finite samples), same unit as the knee columns (deg)."""
        err = self.knee_error
        return rmse(err[np.isfinite(err)])

    def _in_cycles(self, err: np.ndarray) -> np.ndarray:
        mask = cycles_mask(self.run.time_s, self.cycles)
        return err[mask & np.isfinite(err)]

    @property
    def cycles_rmse(self) -> float:
        """Knee RMSE against the measured angle over the samples inside the analysed cycles
        (``t0 <= t <= t1`` of any), deg."""
        return rmse(self._in_cycles(self.knee_error))

    @property
    def cycles_peak_abs_error(self) -> float:
        """Largest |simulated − measured| inside the analysed cycles (deg)."""
        return float(np.max(np.abs(self._in_cycles(self.knee_error))))

    @property
    def cycles_tracking_rmse(self) -> float:
        """RMSE against the tracked reference inside the cycles (deg): the definition of the
        run's own ``knee_rmse_deg`` (``knee simulate``)."""
        return rmse(self._in_cycles(self.tracking_error))

    @property
    def cycles_tracking_peak_abs_error(self) -> float:
        """Largest |simulated − reference| inside the cycles (the run's
        ``knee_max_abs_error_deg``)."""
        return float(np.max(np.abs(self._in_cycles(self.tracking_error))))

    @property
    def overall_peak_abs_error(self) -> float:
        """Largest |simulated − measured| over the whole run (deg)."""
        err = self.knee_error
        return float(np.max(np.abs(err[np.isfinite(err)])))


def valid_loads(run: RunData, column: str) -> np.ndarray:
    """A load column with the samples the plant reported invalid (``model_valid`` 0,
    :mod:`knee_model.validity`) set to NaN: those are counted in the run's
    ``model_validity_violations``, never shown as loads."""
    values = np.array(run.column(column), dtype=float)
    if run.has('model_valid') and run.column('model_valid').dtype.kind == 'f':
        values[run.column('model_valid') == 0] = np.nan
    return values


def model_knee_moment_nm_per_kg(run: RunData) -> np.ndarray | None:
    """The plant's knee moment per kg, extensor + (:data:`MODEL_KNEE_MOMENT`), where the run can
    be compared with the recording's inverse dynamics: a healthy run with the muscle and passive
    moment columns, the inverse dynamics somewhere finite and the subject's body mass in its
    summary; ``None`` otherwise.  Invalid plant samples are NaN (:func:`valid_loads`)."""
    needed = ('knee_moment_nm', 'passive_knee_moment_nm', INVERSE_DYNAMICS_KNEE_MOMENT.column)
    mass = run.summary.get('body_mass_kg')
    if (run.mode != 'healthy' or not isinstance(mass, (int, float)) or not mass > 0
            or not all(run.has(c) and run.column(c).dtype.kind == 'f' for c in needed)
            or not np.isfinite(run.column(INVERSE_DYNAMICS_KNEE_MOMENT.column)).any()):
        return None
    return -(valid_loads(run, 'knee_moment_nm') + valid_loads(run, 'passive_knee_moment_nm')) / float(mass)


def analyse_run(run: RunData, points: int = NORMALISED_POINTS) -> RunAnalysis:
    """Cycles from the run's heel strikes (its ``side``), knee errors per cycle, curves, peaks."""
    t = run.time_s
    cycles = gait_cycles(run.events_of(run.side, 'heel_strike'), float(t[0]), float(t[-1]))
    from_events = bool(cycles)
    if not cycles:
        cycles = [(float(t[0]), float(t[-1]) + 1e-9)]
    measured = run.column(run.measured_column)
    simulated = run.column(SIMULATED_KNEE.column)
    errors = cycle_errors(t, measured, simulated, cycles)
    windows = [(a, min(b, float(t[-1]))) for a, b in cycles]
    loads = {q.column: valid_loads(run, q.column) for q in LOADS
             if run.has(q.column) and run.column(q.column).dtype.kind == 'f'}
    normalised = {}
    for q in (RECORDED_KNEE, REFERENCE_KNEE, SIMULATED_KNEE, *LOADS):
        if (run.has(q.column) and run.column(q.column).dtype.kind == 'f'
                and np.isfinite(run.column(q.column)).any()):
            try:
                normalised[q.column] = normalise_cycles(t, loads.get(q.column, run.column(
                    q.column)), windows, points, skip_non_finite=True)
            except ValueError:  # NaN in every cycle: no curve, the peaks table still says so
                pass
    moment = model_knee_moment_nm_per_kg(run)
    if moment is not None:
        for q, values in ((MODEL_KNEE_MOMENT, moment),
                          (INVERSE_DYNAMICS_KNEE_MOMENT, run.column(INVERSE_DYNAMICS_KNEE_MOMENT.column))):
            try:
                normalised[q.column] = normalise_cycles(t, values, windows, points, skip_non_finite=True)
            except ValueError:  # undefined in every cycle
                normalised.pop(MODEL_KNEE_MOMENT.column, None)
                break
    peaks = {col: cycle_peaks(t, v, cycles) for col, v in loads.items() if np.isfinite(v).any()}
    return RunAnalysis(run=run, cycles=cycles, cycles_from_events=from_events, errors=errors,
                       normalised=normalised, load_peaks=peaks)

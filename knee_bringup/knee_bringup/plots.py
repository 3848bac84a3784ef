"""Report figures (PNG), drawn headless with matplotlib's object API (no pyplot, no display).

* :func:`plot_knee_time` -- the thesis's comparison figures (7.3 healthy, 7.5 orthosis): knee
  flexion over time, measured (blue, solid) against simulated (red, dashed), as the thesis draws
  them, with the heel strikes marked and the error underneath.
* :func:`plot_knee_cycle` -- the same time-normalised to the gait cycle (0 % = heel strike),
  mean ± SD over cycles (a band only with two or more cycles), with the normative mean of
  Schwartz et al. 2008 (ANCHORS.md, which gives no SD: no normal band) in grey.
* :func:`plot_loads` -- orthosis and knee loads over the gait cycle (strap forces, screw force,
  motor torque, ACL/PCL and quadriceps tension), mean ± SD, healthy against orthosis run when both
  are given; each axis says the load's sign convention (:attr:`Quantity.sign`).
* :func:`plot_drift` -- a long session over time: per-cycle knee error and load peaks against the
  cycle's start, the controller's fault episodes shaded.

Pure module (no rclpy).
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from knee_bringup.metrics import (NORMATIVE_KNEE_FLEXION_DEG, NORMATIVE_KNEE_FLEXION_PCT,
                                  VS_RECORDING, NormalisedCycles, RunAnalysis)
from knee_bringup.runfiles import (INVERSE_DYNAMICS_KNEE_MOMENT, LOADS, MODEL_KNEE_MOMENT, REFERENCE_KNEE,
                                   SIMULATED_KNEE, Quantity)

#: thesis colours: measured (mocap) blue solid, simulation red dashed (Figures 7.3 / 7.5).
MEASURED_STYLE = {'color': 'tab:blue', 'linestyle': '-', 'linewidth': 1.6}
SIMULATED_STYLE = {'color': 'tab:red', 'linestyle': '--', 'linewidth': 1.6}
#: colours of the runs when a healthy and an orthosis run are compared.
MODE_COLOURS = {'healthy': 'tab:green', 'orthosis': 'tab:purple', 'assist': 'tab:orange'}
DPI = 120
#: the tracked reference is drawn when it departs from the measured angle by more than this (deg).
REFERENCE_SHOWN_ABOVE_DEG = 0.05

#: the shade of the alternate gait cycles in the time plot.
CYCLE_SHADE = '0.93'
#: legend text of the normative curve (its source gives the group mean, no SD).
NORMATIVE_LABEL = 'normative mean (Schwartz et al. 2008; the source gives no SD)'

FIGURE_TITLES = {
    'healthy': 'healthy knee model vs motion capture (cf. thesis Fig. 7.3)',
    'orthosis': 'knee + orthosis model vs motion capture (cf. thesis Fig. 7.5)',
    'assist': "weak patient's knee + orthosis model vs motion capture",
}


#: fewest cycles for a standard deviation: one cycle is drawn as itself, without a band.
SD_MIN_CYCLES = 2


def band_label(what: str, cycles: int) -> str:
    """Legend text of a curve over ``cycles`` gait cycles: mean ± SD only with two or more."""
    if cycles >= SD_MIN_CYCLES:
        return f'{what}, mean ± SD (n = {cycles})'
    return f'{what} (1 cycle)' if cycles == 1 else what


def _band(ax: Axes, pct: np.ndarray, cyc: NormalisedCycles, what: str, **style: Any) -> None:
    n = int(cyc.cycles.shape[0])
    ax.plot(pct, cyc.mean, label=band_label(what, n), **style)
    if n >= SD_MIN_CYCLES:
        ax.fill_between(pct, cyc.mean - cyc.sd, cyc.mean + cyc.sd, color=style.get('color'),
                        alpha=0.18, linewidth=0)


def axis_label(q: Quantity) -> str:
    """A load's axis label: unit and, where the sign means something, the sign convention."""
    return f'{q.unit}, {q.sign}' if q.sign else q.unit


def _over_cycles(analyses: Sequence[RunAnalysis], columns: Sequence[str]) -> str:
    """'mean ± SD over cycles' when some curve has two or more cycles, else 'one cycle'."""
    most = max((a.normalised[c].cycles.shape[0] for a in analyses for c in columns
                if c in a.normalised), default=0)
    return 'mean ± SD over cycles' if most >= SD_MIN_CYCLES else 'one cycle'


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def knee_time_figure(analysis: RunAnalysis, others: Sequence[RunAnalysis] = ()) -> Figure:
    """Knee flexion over time, measured vs simulated, heel strikes marked, error below; other
    runs' simulated knee (and error) overlaid in their mode's colour."""
    run = analysis.run
    t = run.time_s
    measured = run.column(analysis.measured_column)
    simulated = run.column(SIMULATED_KNEE.column)
    fig = Figure(figsize=(9, 5.5), layout='constrained')
    ax, ax_err = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.3))
    ax.plot(t, measured, label='measured (motion capture)', **MEASURED_STYLE)
    reference = run.column(REFERENCE_KNEE.column)
    if analysis.measured_column != REFERENCE_KNEE.column and np.nanmax(
            np.abs(reference - measured)) > REFERENCE_SHOWN_ABOVE_DEG:
        ax.plot(t, reference, color='0.35', linestyle=':', linewidth=1.4,
                label='reference tracked (within the range-of-motion limits)')
    ax.plot(t, simulated, label=f'simulated ({run.mode} model)', **SIMULATED_STYLE)
    for other in others:
        style = {'color': MODE_COLOURS[other.run.mode], 'linestyle': '-.', 'linewidth': 1.3}
        ax.plot(other.run.time_s, other.run.column(SIMULATED_KNEE.column),
                label=f'simulated ({other.run.mode} model)', **style)
        ax_err.plot(other.run.time_s, other.knee_error, **style)
    err = simulated - measured
    ax_err.plot(t, err, color='0.25', linewidth=1.2)
    ax_err.axhline(0.0, color='0.6', linewidth=0.8)
    if analysis.cycles_from_events:
        for k, (t0, t1) in enumerate(analysis.cycles):
            if k % 2 == 0:
                ax.axvspan(t0, t1, color=CYCLE_SHADE, zorder=0,
                           label='full gait cycle (every other one shaded)' if k == 0 else None)
                ax_err.axvspan(t0, t1, color=CYCLE_SHADE, zorder=0)
        hs = sorted({c[0] for c in analysis.cycles} | {c[1] for c in analysis.cycles})
        for a in (ax, ax_err):
            for x in hs:
                a.axvline(x, color='0.55', linestyle=':', linewidth=0.9)
        ax.plot([], [], color='0.55', linestyle=':', label=f'{run.side} heel strike')
    ax.set_ylabel('knee flexion (deg)')
    fig.suptitle(FIGURE_TITLES[run.mode] + f' — {run.side} knee', fontsize=10)
    # the legend above the axes: the curves fill the whole plot area
    ax.legend(loc='lower left', bbox_to_anchor=(0.0, 1.0), ncols=3, fontsize=7.5,
              frameon=False)
    ax.grid(alpha=0.3)
    ax_err.set_ylabel('error (deg)\nsim − meas')
    ax_err.set_xlabel('time (s)')
    ax_err.grid(alpha=0.3)
    where = 'over the gait cycles' if analysis.cycles_from_events else 'over the run'
    ax_err.text(0.99, 0.92, f'{where}: knee RMSE {VS_RECORDING} {analysis.cycles_rmse:.2f}°, '
                f'peak |error| {analysis.cycles_peak_abs_error:.2f}°',
                transform=ax_err.transAxes, ha='right', va='top', fontsize=8,
                bbox={'facecolor': 'white', 'alpha': 0.85, 'edgecolor': 'none'})
    return fig


def plot_knee_time(analysis: RunAnalysis, path: Path,
                   others: Sequence[RunAnalysis] = ()) -> Path:
    """Write :func:`knee_time_figure` to ``path`` (PNG)."""
    return _save(knee_time_figure(analysis, others), path)


def knee_cycle_figure(analysis: RunAnalysis, others: Sequence[RunAnalysis] = ()) -> Figure:
    """Time-normalised knee flexion, mean ± SD over cycles; other runs' simulations overlaid."""
    run = analysis.run
    fig = Figure(figsize=(8, 5), layout='constrained')
    ax = fig.subplots()
    meas = analysis.normalised.get(analysis.measured_column)
    if meas is not None:
        _band(ax, meas.percent, meas, 'measured', **MEASURED_STYLE)
    sim = analysis.normalised.get(SIMULATED_KNEE.column)
    if sim is not None:
        _band(ax, sim.percent, sim, f'simulated ({run.mode})', **SIMULATED_STYLE)
    for other in others:
        o = other.normalised.get(SIMULATED_KNEE.column)
        if o is not None:
            _band(ax, o.percent, o, f'simulated ({other.run.mode})',
                  color=MODE_COLOURS[other.run.mode], linestyle='-.', linewidth=1.4)
    # the normative source (docs/anchors.md "Gait") gives the group mean only: no band
    ax.plot(NORMATIVE_KNEE_FLEXION_PCT, NORMATIVE_KNEE_FLEXION_DEG, 'o', color='0.45',
            markersize=4, label=NORMATIVE_LABEL)
    ax.set_xlim(0, 100)
    xlabel = ('gait cycle (% from heel strike)' if analysis.cycles_from_events
              else 'run (% of duration; no gait events found)')
    ax.set_xlabel(xlabel)
    ax.set_ylabel('knee flexion (deg)')
    ax.set_title(f'{run.side} knee over the gait cycle — {run.mode} model vs motion capture',
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper left')
    return fig


def plot_knee_cycle(analysis: RunAnalysis, path: Path,
                    others: Sequence[RunAnalysis] = ()) -> Path:
    """Write :func:`knee_cycle_figure` to ``path`` (PNG)."""
    return _save(knee_cycle_figure(analysis, others), path)


def knee_moment_figure(analysis: RunAnalysis) -> Figure:
    """The plant's knee moment per kg (muscles + passive tissue) against the recording's inverse
    dynamics over the gait cycle, mean ± SD, with the summary's RMSE and r in the title."""
    if not analysis.has_knee_moment:
        raise ValueError(f'{analysis.run.path}: no knee moment to compare (a healthy run with the '
                         'ground loads has one)')
    run = analysis.run
    fig = Figure(figsize=(8, 4.5), layout='constrained')
    ax = fig.subplots()
    ref = analysis.normalised[INVERSE_DYNAMICS_KNEE_MOMENT.column]
    sim = analysis.normalised[MODEL_KNEE_MOMENT.column]
    _band(ax, ref.percent, ref, 'inverse dynamics (recording)', **MEASURED_STYLE)
    _band(ax, sim.percent, sim, f'model ({run.mode}): muscles + passive', **SIMULATED_STYLE)
    ax.axhline(0.0, color='0.6', linewidth=0.8)
    ax.set_xlim(0, 100)
    ax.set_xlabel('gait cycle (% from heel strike)' if analysis.cycles_from_events
                  else 'run (% of duration; no gait events found)')
    ax.set_ylabel(f'knee moment ({axis_label(MODEL_KNEE_MOMENT)})')
    rmse_v, r_v = run.summary.get('knee_moment_rmse_nm_per_kg'), run.summary.get('knee_moment_r')
    agreement = (f': RMSE {rmse_v:.3f} N·m/kg, r {r_v:.2f}'
                 if isinstance(rmse_v, float) and isinstance(r_v, float) else '')
    ax.set_title(f'{run.side} knee moment over the gait cycle{agreement}', fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='best')
    return fig


def plot_knee_moment(analysis: RunAnalysis, path: Path) -> Path:
    """Write :func:`knee_moment_figure` to ``path`` (PNG)."""
    return _save(knee_moment_figure(analysis), path)


def drive_figure(analysis: RunAnalysis) -> Figure:
    """The motor's operating points over the gait cycles in the torque-speed plane, against the
    drive's envelope (summary.json ``drive.ratings``: the current limit, the supply voltage's
    torque-speed line in the driving quadrants, the continuous torque)."""
    run = analysis.run
    r = run.summary['drive']['ratings']
    t_p, t_c, t_s, w0 = (float(r[k]) for k in ('motor_peak_torque_nm', 'motor_continuous_torque_nm',
                                               'motor_stall_torque_nm', 'motor_no_load_speed_rad_s'))
    t = run.time_s
    inside = np.zeros(t.size, bool)
    for a, b in analysis.cycles:
        inside |= (t >= a) & (t <= b)
    w, tau = run.column('motor_speed_rad_s')[inside], run.column('motor_torque_nm')[inside]
    fig = Figure(figsize=(7, 4.6), layout='constrained')
    ax = fig.subplots()
    ws = np.linspace(-w0, w0, 401)
    up = np.minimum(t_p, t_s * (1.0 - ws / w0))
    down = -np.minimum(t_p, t_s * (1.0 + ws / w0))
    ax.plot(ws, up, color='k', linewidth=1.4, label='envelope: current limit and torque-speed line')
    ax.plot(ws, down, color='k', linewidth=1.4)
    ax.axhspan(-t_c, t_c, color='tab:green', alpha=0.12, label=f'continuous torque ±{t_c:g} N·m')
    ax.scatter(w, tau, s=4, color=MODE_COLOURS[run.mode], alpha=0.5,
               label=f'operating points over {len(analysis.cycles)} gait cycle(s)')
    ax.axhline(0.0, color='0.6', linewidth=0.6)
    ax.axvline(0.0, color='0.6', linewidth=0.6)
    ax.set_xlabel('motor speed (rad/s, + = lengthening the screw)')
    ax.set_ylabel('motor torque (N·m, + = lengthening the screw)')
    ax.set_xlim(-1.05 * w0, 1.05 * w0)
    ax.set_ylim(-1.15 * t_p, 1.15 * t_p)
    ax.grid(alpha=0.3)
    fig.legend(fontsize=7, loc='outside lower center', ncol=2)
    fig.suptitle(f'motor torque-speed over the gait cycles, {run.side} knee', fontsize=10)
    return fig


def plot_drive(analysis: RunAnalysis, path: Path) -> Path:
    """Write :func:`drive_figure` to ``path`` (PNG)."""
    return _save(drive_figure(analysis), path)


def loads_figure(analyses: Sequence[RunAnalysis]) -> Figure:
    """Loads over the gait cycle (mean ± SD) for each run; one panel per load any run has."""
    if not analyses:
        raise ValueError('plot_loads: no runs given')
    present = [q for q in LOADS if any(q.column in a.normalised for a in analyses)]
    ncols = 2
    nrows = (len(present) + ncols - 1) // ncols
    fig = Figure(figsize=(9, 2.3 * nrows + 0.6), layout='constrained')
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True)).ravel()
    for ax, q in zip(axes, present):
        for a in analyses:
            if q.column not in a.normalised:
                continue
            cyc = a.normalised[q.column]
            _band(ax, cyc.percent, cyc, a.run.mode, color=MODE_COLOURS[a.run.mode],
                  linewidth=1.4)
        ax.set_title(q.label, fontsize=9)
        ax.set_ylabel(axis_label(q))
        ax.set_xlim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='best')
    for ax in axes[len(present):]:
        ax.set_visible(False)
    for ax in axes[max(0, len(present) - ncols):len(present)]:
        ax.set_xlabel('gait cycle (%)')
        ax.xaxis.set_tick_params(labelbottom=True)
    side = analyses[0].run.side
    over = _over_cycles(analyses, [q.column for q in present])
    fig.suptitle(f'loads over the gait cycle, {side} knee ({over})', fontsize=10)
    return fig


def plot_loads(analyses: Sequence[RunAnalysis], path: Path) -> Path:
    """Write :func:`loads_figure` to ``path`` (PNG)."""
    return _save(loads_figure(analyses), path)


def _shade_faults(ax: Axes, faults: Sequence[dict], t_end: float) -> None:
    for i, f in enumerate(faults):
        end = f.get('end_s')
        ax.axvspan(float(f['start_s']), float(end if end is not None else t_end),
                   color='tab:orange', alpha=0.3, linewidth=0,
                   label='controller not in normal operation' if i == 0 else None)


def plot_drift(analysis: RunAnalysis, path: Path) -> Path:
    """A long session over time: per-cycle knee RMSE and peak |error| (top) and each load's
    per-cycle peak (below), against the cycle's start; the supervisor's fault episodes
    (summary.json ``faults``) shaded.  Flat lines: no drift."""
    run = analysis.run
    t0 = np.array([e.t0_s for e in analysis.errors])
    faults = list(run.summary.get('faults') or [])
    t_end = float(run.time_s[-1])
    forces = [q for q in LOADS if q.column in analysis.load_peaks and q.unit == 'N']
    others = [q for q in LOADS if q.column in analysis.load_peaks and q.unit != 'N']
    nrows = 1 + bool(forces) + bool(others)
    fig = Figure(figsize=(9, 2.4 * nrows + 0.6), layout='constrained')
    axes = np.atleast_1d(fig.subplots(nrows, 1, sharex=True))
    ax = axes[0]
    ax.plot(t0, [e.rmse for e in analysis.errors], '.-', color='tab:red',
            label=f'knee RMSE {VS_RECORDING}')
    ax.plot(t0, [e.peak_abs_error for e in analysis.errors], '.-', color='tab:gray',
            label=f'peak |error| {VS_RECORDING}')
    _shade_faults(ax, faults, t_end)
    ax.set_ylabel('knee error (deg)')
    ax.set_title('knee tracking per gait cycle (simulated − measured)', fontsize=9)
    panels = [(forces, 'peak per cycle (N)'), (others, 'peak per cycle')]
    for ax, (qs, label) in zip(axes[1:], [p for p in panels if p[0]]):
        for q in qs:
            ax.plot(t0, analysis.load_peaks[q.column], '.-', linewidth=1.0,
                    label=f'{q.label} ({axis_label(q)})')
        _shade_faults(ax, faults, t_end)
        ax.set_ylabel(label)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='upper right')
    axes[-1].set_xlabel('cycle start (s)')
    n_bad = run.summary.get('model_validity_violations') or 0
    fig.suptitle(f'{run.mode} run over the session: {len(analysis.errors)} cycles, '
                 f'{len(faults)} fault episode(s), {n_bad} invalid plant sample(s) left out',
                 fontsize=10)
    return _save(fig, path)

"""``knee kinetics FILE --out DIR``: force plates + markers -> joint moments, powers, ground loads.

The force plates are FILE's own (C3D ``FORCE_PLATFORM``, a Nexus CSV's Devices section), or with
``--forces FORCES`` a separate file's (an OpenSim external-loads ``*_grf.mot``, a Nexus CSV with
a Devices section, a C3D) for markers from a TRC, CSV or C3D; the two must share one clock and
lab frame (:func:`knee_mocap.forceplate.check_time_base`: one line naming the file and field).

Writes ``DIR/kinetics.csv`` (``time_s`` and, per side with the Plug-in Gait markers,
``<side>_knee_moment_nm_per_kg`` (sagittal, extensor positive, as Vicon's ``KneeMoment`` X),
``<side>_knee_moment_y_nm_per_kg``, ``<side>_knee_moment_z_nm_per_kg``,
``<side>_knee_power_w_per_kg``, ``<side>_knee_force_x_n``/``_y_n``/``_z_n`` (tibia frame),
``<side>_ankle_moment_nm_per_kg``, ``<side>_hip_moment_nm_per_kg``, ``<side>_grf_x_n``/``_y_n``/
``_z_n`` and ``<side>_cop_x_m``/``_y_m``/``_z_m`` (the contract's lab frame: x walking, y up, z
right), ``<side>_in_stance`` (0/1); empty cells where undefined), ``DIR/events.csv`` (``side,
event, time_s, source``: force-plate events and the file's or the markers' events) and
``DIR/knee_moment_cycle.png`` (the sagittal knee moment over full gait cycles).  Method:
:mod:`knee_mocap.kinetics`, docs/kinetics.md.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from knee_mocap.angles_cli import _events, _prepare_out, save_cycle_figure, write_events_csv
from knee_mocap.events import EVENT_SOURCES, GaitEvent, full_cycles, normalise_cycles
from knee_mocap.forceplate import POINT_RATE_METHODS, summary_lines
from knee_mocap.kinetics import PIG_POINT_RATE_METHOD, RecordingKinetics, compute_kinetics
from knee_mocap.recording import load_recording
from knee_mocap.subject import load_subject

HELP = 'force plates + markers -> knee, ankle and hip moments, powers and ground loads (CSV, plot)'

#: Normal sagittal knee moment in walking, loading-response extensor peak (docs/anchors.md,
#: "Gait kinetics": Winter 2009, ch. 5): range (N.m/kg) and where in the cycle (%).
NORMAL_LOADING_PEAK_NM_PER_KG = (0.4, 0.7)
NORMAL_LOADING_PEAK_PCT = (10.0, 15.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('file', type=Path, help='recording with the markers, and the force plates'
                        ' unless --forces: .c3d or Vicon Nexus .csv (Devices section); with'
                        ' --forces also .trc')
    parser.add_argument('--forces', type=Path, default=None, metavar='FORCES',
                        help='the ground reactions from a separate file: OpenSim external loads'
                             ' (*_grf.mot), a Nexus .csv with a Devices section or a .c3d; same'
                             ' clock (rate a multiple of the markers\', first sample at the first'
                             ' frame) and lab frame as FILE')
    parser.add_argument('--out', type=Path, required=True,
                        help='output directory (created; refused if it exists and is not empty)')
    parser.add_argument('--subject', type=Path, default=None,
                        help='subject file with the body mass and Plug-in Gait measurements '
                             '(default: the C3D PROCESSING values)')
    parser.add_argument('--cutoff-hz', type=float, default=0.0,
                        help='one zero-phase low-pass for markers and forces, Hz; 0 = none, as '
                             'Plug-in Gait on trajectories Nexus has filtered (default 0)')
    parser.add_argument('--threshold-n', type=float, default=None,
                        help='vertical force below which a plate is unloaded, N (default 20)')
    parser.add_argument('--point-rate', choices=POINT_RATE_METHODS, default=PIG_POINT_RATE_METHOD,
                        help='how the plate signal is brought to the frame rate (default '
                             f'{PIG_POINT_RATE_METHOD!r}, as Plug-in Gait)')


def _cell(v: float, fmt: str) -> str:
    return format(v, fmt) if np.isfinite(v) else ''


def kinetics_columns(kin: RecordingKinetics) -> dict[str, np.ndarray]:
    """The CSV's columns (name -> (n,) values, NaN where undefined), in the file's order."""
    cols: dict[str, np.ndarray] = {}
    axes = kin.lab_axes
    for side in kin.joints.sides:
        m = kin.joints.moment_nm_per_kg[side]
        cols[f'{side}_knee_moment_nm_per_kg'] = m['knee'][:, 0]
        cols[f'{side}_knee_moment_y_nm_per_kg'] = m['knee'][:, 1]
        cols[f'{side}_knee_moment_z_nm_per_kg'] = m['knee'][:, 2]
        cols[f'{side}_knee_power_w_per_kg'] = kin.joints.power_w_per_kg[side]['knee']
        for k, axis in enumerate('xyz'):
            cols[f'{side}_knee_force_{axis}_n'] = kin.joints.force_n[side]['knee'][:, k]
        cols[f'{side}_ankle_moment_nm_per_kg'] = m['ankle'][:, 0]
        cols[f'{side}_hip_moment_nm_per_kg'] = m['hip'][:, 0]
        load = kin.feet[side]
        stance = load.in_stance & kin.valid[side]
        grf = np.where(stance[:, None], load.force_n @ axes.T, np.nan)
        grf = np.where((~load.in_stance & kin.valid[side])[:, None], 0.0, grf)
        cop = np.where(stance[:, None], load.cop_m @ axes.T, np.nan)
        for k, axis in enumerate('xyz'):
            cols[f'{side}_grf_{axis}_n'] = grf[:, k]
        for k, axis in enumerate('xyz'):
            cols[f'{side}_cop_{axis}_m'] = cop[:, k]
        cols[f'{side}_in_stance'] = np.where(kin.valid[side], load.in_stance.astype(float), np.nan)
    return cols


def write_kinetics_csv(path: Path, time_s: np.ndarray, cols: dict[str, np.ndarray]) -> int:
    """Write kinetics.csv (every frame; empty cells where undefined); returns the row count."""
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(['time_s'] + list(cols))
        for i, t in enumerate(time_s):
            row = [f'{t:.6f}']
            for name, v in cols.items():
                row.append(_cell(v[i], '.0f') if name.endswith('_in_stance') else _cell(v[i], '.5g'))
            w.writerow(row)
    return int(time_s.size)


def plot_knee_moment(path: Path, kin: RecordingKinetics, events: list[GaitEvent], title: str
                     ) -> dict[str, int]:
    """Sagittal knee moment over full gait cycles (each cycle, and their mean), per side."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    sides = kin.joints.sides
    fig, axes = plt.subplots(1, len(sides), figsize=(5.5 * len(sides), 4), squeeze=False,
                             sharey=True)
    pct = np.linspace(0, 100, 101)
    counts: dict[str, int] = {}
    t = kin.joints.time_s
    for ax, side in zip(axes[0], sides):
        lo, hi = NORMAL_LOADING_PEAK_NM_PER_KG
        a, b = NORMAL_LOADING_PEAK_PCT
        ax.fill_between([a, b], [lo, lo], [hi, hi], color='green', alpha=0.2,
                        label='normal loading-response peak (Winter 2009)')
        cyc = normalise_cycles(t, kin.joints.moment_nm_per_kg[side]['knee'][:, 0],
                               full_cycles(events, side), valid=kin.valid[side])
        cyc = cyc[np.all(np.isfinite(cyc), axis=1)] if cyc.size else cyc
        counts[side] = int(cyc.shape[0])
        if cyc.shape[0]:
            for c in cyc:
                ax.plot(pct, c, color='grey', lw=0.8, alpha=0.6)
            label = 'one cycle' if cyc.shape[0] == 1 else f'mean of {cyc.shape[0]} cycles'
            ax.plot(pct, cyc.mean(axis=0), lw=2, label=label)
        else:
            ax.text(0.5, 0.5, 'no full gait cycle with force data', ha='center', va='center',
                    transform=ax.transAxes)
        ax.axhline(0.0, color='k', lw=0.6)
        ax.set_title(f'{side} knee')
        ax.set_xlabel('gait cycle (%)')
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    save_cycle_figure(fig, axes[0][0], 'knee moment (N·m/kg, internal, extensor +)', title, path)
    return counts


def run(args: argparse.Namespace) -> int:
    rec = load_recording(args.file)
    subject = load_subject(args.subject) if args.subject else None
    kin = compute_kinetics(rec, subject=subject, point_rate_method=args.point_rate,
                           cutoff_hz=args.cutoff_hz or None, threshold_n=args.threshold_n,
                           forces=args.forces)
    gait, source = _events(rec, 'auto')
    gait = [e if e.source or source not in EVENT_SOURCES else GaitEvent(e.side, e.event, e.t, source)
            for e in gait]
    events = sorted(gait + list(kin.feet.events), key=lambda e: (e.t, e.side))
    _prepare_out(args.out)
    cols = kinetics_columns(kin)
    rows = write_kinetics_csv(args.out / 'kinetics.csv', kin.joints.time_s, cols)
    write_events_csv(args.out / 'events.csv', events)
    counts = plot_knee_moment(args.out / 'knee_moment_cycle.png', kin, gait,
                              f'{args.file.name}: sagittal knee moment (Plug-in Gait inverse dynamics)')
    forces = args.forces
    print(f'{args.file.name}: {rows} frames at {rec.rate_hz:g} Hz, sides'
          f' {", ".join(kin.joints.sides)}, body mass {kin.joints.body_mass_kg:g} kg'
          + (f'; ground reactions from {forces.name}' if forces is not None else ''))
    for line in summary_lines(kin.feet):
        print(f'  {line}')
    for side in kin.joints.sides:
        m = kin.joints.moment_nm_per_kg[side]['knee'][:, 0]
        stance = kin.feet[side].in_stance & kin.valid[side]
        peak = np.nanmax(m[stance]) if np.any(stance) else float('nan')
        print(f'  {side}: {int(stance.sum())} stance frames with force data; knee extensor moment'
              f' peak {peak:.2f} N·m/kg; {counts[side]} full cycle(s) plotted')
    print(f'wrote {args.out}/kinetics.csv, events.csv, knee_moment_cycle.png')
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='knee kinetics', description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))

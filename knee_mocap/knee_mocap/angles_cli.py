"""``knee angles FILE --out DIR``: marker recording -> knee angles CSV, gait events, cycle plot.

Writes ``DIR/angles.csv`` (``time_s``, then per side found ``<side>_knee_flexion_deg``,
``<side>_thigh_inclination_deg``), ``DIR/events.csv`` (``side, event, time_s, source``) and
``DIR/knee_angle_cycle.png`` (knee flexion against the gait cycle, mean +- SD over full cycles,
one panel per side).  Frames inside over-long gaps are left out (blank cells; rows with no side
valid are dropped).  An existing non-empty ``DIR`` is refused (the contract: never overwrite).
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import Any

import numpy as np

from knee_mocap.angles import KNEE_CENTRES, METHODS, KneeAngles, compute_knee_angles
from knee_mocap.events import EVENT_SOURCES, GaitEvent, detect_events, full_cycles, normalise_cycles
from knee_mocap.filters import DEFAULT_CUTOFF_HZ, DEFAULT_ORDER
from knee_mocap.recording import (DEFAULT_MAX_GAP_S, FORMATS, Recording, load_aliases,
                                  load_marker_index, load_recording)
from knee_mocap.errors import SubjectError
from knee_mocap.subject import (SubjectMeasurements, ask_positive, from_processing, load_subject,
                                missing_processing)

HELP = ('marker recording (C3D, Nexus CSV, TRC, .mat) or accelerometer log -> knee angles CSV,'
        ' gait events and a plot')
#: ``--format`` choices: the marker formats of load_recording plus accelerometer logs.
CLI_FORMATS = FORMATS + ('accel',)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('file', type=Path, help='recording: .c3d, Vicon Nexus .csv, .trc or .mat')
    parser.add_argument('--out', type=Path, required=True,
                        help='output directory (created; refused if it exists and is not empty)')
    parser.add_argument('--method', choices=METHODS, default='auto',
                        help="knee-flexion method (default 'auto': the marker set's own, 'pig' "
                             "for Plug-in Gait, 'midpoint' for epicondyle sets, else the "
                             "'three_point' estimate)")
    parser.add_argument('--marker-set', default=None, metavar='NAME|FILE',
                        help='marker set: a built-in name (plug_in_gait, opensim_gait, '
                             'rajagopal, mocap_toolbox, cast) or a YAML set file '
                             '(config/marker_set_example.yaml); default: recognised from the '
                             'marker names')
    parser.add_argument('--static', type=Path, default=None, metavar='FILE',
                        help='static trial with the anatomical landmarks the movement lacks '
                             '(rebuilt through the segment clusters, CAST); default: the '
                             "subject file's static_trial")
    parser.add_argument('--knee-centre', choices=KNEE_CENTRES, default='epicondyles',
                        help="knee centre of the epicondyle sets (method midpoint): "
                             "'epicondyles', their midpoint (default), or 'functional', the "
                             "point of the movement's flexion axis (SARA, Ehrig 2007) nearest "
                             'it: for a static trial whose cluster sits differently from the '
                             'movement (docs/mocap.md, "Validation against OpenSim")')
    parser.add_argument('--trial', default=None, metavar='NAME',
                        help='the structure to read from a .mat file holding several '
                             '(MoCap Toolbox); they are listed when it is needed')
    parser.add_argument('--subject', type=Path, default=None,
                        help='subject file: the one `knee subject` writes (subject: mapping) or '
                             'the Plug-in Gait layout of config/subject_example.yaml (default: the '
                             'C3D PROCESSING measurements)')
    parser.add_argument('--format', dest='fmt', choices=CLI_FORMATS, default='auto',
                        help="file format (default: detected from the content); 'accel' = "
                             'accelerometer log (thigh + shank sensors, docs/accelerometers.md)')
    parser.add_argument('--cutoff-hz', type=float, default=DEFAULT_CUTOFF_HZ,
                        help='Butterworth low-pass cutoff, Hz; 0 = no filter '
                             f'(default {DEFAULT_CUTOFF_HZ:g})')
    parser.add_argument('--order', type=int, default=DEFAULT_ORDER,
                        help=f'Butterworth order (default {DEFAULT_ORDER})')
    parser.add_argument('--max-gap-s', type=float, default=DEFAULT_MAX_GAP_S,
                        help='longest gap filled by cubic spline, s '
                             f'(default {DEFAULT_MAX_GAP_S:g})')
    parser.add_argument('--aliases', type=Path, default=None,
                        help='YAML marker aliases (aliases: {OtherName: LKNE})')
    parser.add_argument('--events', choices=('auto', 'file', 'markers'), default='auto',
                        help="gait events: stored in the file, detected from markers (Zeni 2008), "
                             "or 'auto' (stored if any, else detected)")
    parser.add_argument('--marker-map', type=Path, default=None,
                        help='YAML marker index map for the thesis .mat Data matrix (RKNE: 86)')
    parser.add_argument('--rate', type=float, default=None,
                        help='frame rate, Hz, for .mat files that do not store it')
    parser.add_argument('--units', default=None, help='length unit of a .mat file (default mm)')


def _prepare_out(out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise FileExistsError(f'{out}: output path exists and is not a directory')
        if any(out.iterdir()):
            raise FileExistsError(f'{out}: output directory exists and is not empty '
                                  '(refusing to overwrite; choose a new --out)')
    out.mkdir(parents=True, exist_ok=True)


def _events(rec: Recording, mode: str) -> tuple[list[GaitEvent], str]:
    if mode == 'file' or (mode == 'auto' and rec.events):
        return list(rec.events), 'file'
    try:
        return detect_events(rec), 'markers'
    except ValueError:
        if mode == 'markers':
            raise
        return [], 'none (no pelvis/heel/toe markers)'


def write_angles_csv(path: Path, ka: KneeAngles) -> int:
    """Write angles.csv; returns the number of rows written."""
    cols = ['time_s']
    series = []
    for side in ka.sides:
        cols += [f'{side}_knee_flexion_deg', f'{side}_thigh_inclination_deg']
        series += [np.degrees(ka.flexion_rad[side]), np.degrees(ka.thigh_inclination_rad[side])]
    rows = 0
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for i, t in enumerate(ka.time_s):
            vals = [s[i] for s in series]
            if not any(np.isfinite(v) for v in vals):
                continue
            w.writerow([f'{t:.6f}'] + [f'{v:.4f}' if np.isfinite(v) else '' for v in vals])
            rows += 1
    return rows


def write_events_csv(path: Path, events: list[GaitEvent], source: str = '') -> None:
    """Write events.csv: ``side, event, time_s, source`` (``force`` / ``markers`` / ``file``;
    an event without its own source gets ``source``)."""
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(['side', 'event', 'time_s', 'source'])
        for e in sorted(events, key=lambda e: e.t):
            w.writerow([e.side, e.event, f'{e.t:.6f}', e.source or source])


def plot_cycles(path: Path, ka: KneeAngles, events: list[GaitEvent], title: str
                ) -> dict[str, int]:
    """Knee flexion vs gait cycle, one panel per side: the mean over the full cycles with its
    +- SD band (two cycles or more; one cycle is drawn alone) and the toe-off lines."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ka.sides), figsize=(5.5 * len(ka.sides), 4), squeeze=False,
                             sharey=True)
    pct = np.linspace(0, 100, 101)
    counts: dict[str, int] = {}
    for ax, side in zip(axes[0], ka.sides):
        cyc = normalise_cycles(ka.time_s, np.degrees(ka.flexion_rad[side]),
                               full_cycles(events, side), valid=ka.valid_side[side])
        cyc = cyc[np.all(np.isfinite(cyc), axis=1)] if cyc.size else cyc
        counts[side] = int(cyc.shape[0])
        n_cycles = int(cyc.shape[0])
        if n_cycles:
            m = cyc.mean(axis=0)
            if n_cycles > 1:            # a spread needs two cycles or more
                sd = cyc.std(axis=0, ddof=1)
                ax.fill_between(pct, m - sd, m + sd, alpha=0.3, label='± SD')
                ax.plot(pct, m, lw=2, label=f'mean of {n_cycles} cycles')
            else:
                ax.plot(pct, m, lw=2, label='1 cycle')
            for i, toe_off in enumerate(_toe_off_pct(events, side)):
                ax.axvline(toe_off, color='grey', ls=':', lw=1,
                           label='toe off' if i == 0 else None)
            ax.legend(loc='upper left')
        else:
            ax.text(0.5, 0.5, 'no full gait cycle', ha='center', va='center',
                    transform=ax.transAxes)
        ax.set_title(f'{side} knee ({ka.method})')
        ax.set_xlabel('gait cycle (%)')
        ax.grid(True, alpha=0.3)
    save_cycle_figure(fig, axes[0][0], 'knee flexion (deg)', title, path)
    return counts


def save_cycle_figure(fig: Any, first_axis: Any, ylabel: str, title: str, path: Path) -> None:
    """Label, title, lay out and write a per-side cycle figure, then close it."""
    import matplotlib.pyplot as plt

    first_axis.set_ylabel(ylabel)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _toe_off_pct(events: list[GaitEvent], side: str) -> list[float]:
    out = []
    for t0, t1 in full_cycles(events, side):
        for e in events:
            if e.side == side and e.event == 'toe_off' and t0 < e.t < t1:
                out.append(100.0 * (e.t - t0) / (t1 - t0))
    return out


def _is_accel_log(path: Path, fmt: str) -> bool:
    if fmt == 'accel':
        return True
    if fmt != 'auto':
        return False
    from knee_mocap.accel import is_accelerometer_log
    return is_accelerometer_log(path)


def _accel_angles(path: Path) -> KneeAngles:
    """Knee angles from a thigh + shank accelerometer log (knee_mocap.virtual_imu)."""
    from knee_mocap.accel import read_accelerometer_log
    from knee_mocap.virtual_imu import imu_knee_angles

    log = read_accelerometer_log(path)
    ang = imu_knee_angles(log)
    sides = tuple(s for s in ('left', 'right') if s in ang)
    t = log.time_s - log.time_s[0]
    ka = KneeAngles(time_s=t, rate_hz=log.rate_hz, sides=sides, method='accelerometer')
    for side in sides:
        a = ang[side]
        ka.flexion_rad[side] = a.flexion_rad
        ka.flexion_rate_rad_s[side] = a.flexion_rate_rad_s
        ka.thigh_inclination_rad[side] = a.thigh_inclination_rad
        ka.thigh_rate_rad_s[side] = a.thigh_rate_rad_s
        ka.valid_side[side] = np.isfinite(a.flexion_rad)
    ka.valid = np.logical_and.reduce([ka.valid_side[s] for s in sides])
    return ka


def run_accel(args: argparse.Namespace) -> int:
    ka = _accel_angles(args.file)
    _prepare_out(args.out)
    rows = write_angles_csv(args.out / 'angles.csv', ka)
    write_events_csv(args.out / 'events.csv', [])
    plot_cycles(args.out / 'knee_angle_cycle.png', ka, [],
                f'{args.file.name}: accelerometers (no gait events in the log)')
    print(f'{args.file.name}: accelerometer log, {ka.time_s.size} samples at {ka.rate_hz:g} Hz, '
          f'sides {", ".join(ka.sides)}; no gait events (accelerometer logs carry none)')
    print(f'  wrote {args.out}/angles.csv ({rows} rows), events.csv, knee_angle_cycle.png')
    return 0


def ask_subject(path: Path, values: dict[str, float]) -> SubjectMeasurements:
    """Ask on the terminal for the Plug-in Gait values the recording lacks (mm, by name)."""
    out = {k: float(v) for k, v in values.items()}
    missing = missing_processing(out)
    sys.stderr.write(f'{path.name}: Plug-in Gait needs {len(missing)} subject measurement(s)'
                     ' the file does not have (or give --subject FILE; --method three_point'
                     ' needs none)\n')
    for vicon, field_name in missing:
        out[vicon] = ask_positive(f'  {field_name} (mm, Vicon {vicon}): ', field_name)
    return from_processing(out, source=f'{path} (values typed in)')


def run(args: argparse.Namespace) -> int:
    if _is_accel_log(args.file, args.fmt):
        return run_accel(args)
    aliases = load_aliases(args.aliases) if args.aliases else None
    index = load_marker_index(args.marker_map) if args.marker_map else None
    if args.order < 1:
        raise ValueError(f'--order must be >= 1, got {args.order}')
    subject = load_subject(args.subject) if args.subject else None
    rec = load_recording(args.file, fmt=args.fmt, aliases=aliases, max_gap_s=args.max_gap_s,
                         marker_index=index, rate_hz=args.rate, units=args.units,
                         marker_set=args.marker_set, trial=args.trial)
    if not rec.markers:
        raise ValueError(f'{rec.path}: no marker trajectories in the file (only model outputs?)')
    static = args.static or (Path(subject.static_trial) if subject and subject.static_trial
                             else None)
    try:
        ka = compute_knee_angles(rec, args.method, subject=subject,
                                 cutoff_hz=args.cutoff_hz or None, order=args.order,
                                 static=static, knee_centre=args.knee_centre)
    except SubjectError:
        if subject is not None or not sys.stdin.isatty():
            raise
        # Plug-in Gait without measurements, on a terminal: ask for the few values it needs
        ka = compute_knee_angles(rec, args.method, subject=ask_subject(rec.path, rec.subject),
                                 cutoff_hz=args.cutoff_hz or None, order=args.order,
                                 static=static, knee_centre=args.knee_centre)
    method = ka.method
    events, source = _events(rec, args.events)
    _prepare_out(args.out)
    rows = write_angles_csv(args.out / 'angles.csv', ka)
    write_events_csv(args.out / 'events.csv', events, source if source in EVENT_SOURCES else '')
    counts = plot_cycles(args.out / 'knee_angle_cycle.png', ka, events,
                         f'{rec.path.name}: {method}, {args.order}th-order {args.cutoff_hz:g} Hz')
    long_gaps = [g for g in rec.gaps if not g.filled]
    trial = f' (structure {rec.trial})' if rec.trial else ''
    print(f'{rec.path.name}{trial}: {rec.fmt}, {rec.n_frames} frames at {rec.rate_hz:g} Hz, '
          f'marker set {ka.marker_set}, method {method}, sides {", ".join(ka.sides)}')
    for note in ka.notes:
        print(f'  {note}')
    for side in ka.sides:
        f = np.degrees(ka.flexion_rad[side])
        print(f'  {side}: knee flexion {np.nanmin(f):.1f} .. {np.nanmax(f):.1f} deg, '
              f'{counts.get(side, 0)} full cycles')
    print(f'  events: {len(events)} ({source}); gaps: {sum(g.filled for g in rec.gaps)} filled, '
          f'{len(long_gaps)} too long ({int((~ka.valid).sum())} frames excluded)')
    for g in long_gaps[:10]:
        first, last = rec.frame_number(g.start), rec.frame_number(g.stop - 1)
        print(f'    gap {g.marker}: frames {first}-{last}'
              f' ({g.duration_s:.3f} s) not filled')
    print(f'  wrote {args.out}/angles.csv ({rows} rows), events.csv, knee_angle_cycle.png')
    return 0

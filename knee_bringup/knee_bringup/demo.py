"""``knee demo``: the whole ROS graph on the bundled walking recording, both modes, one report.

    knee demo [--out DIR] [--input FILE] [--side left|right] [--subject FILE] [--no-stance]
              [--no-animation]

1. ``knee launch --mode healthy`` then ``knee launch --mode orthosis`` on the bundled
   vicon-pig-walk recording (separate processes on real DDS, fast mode on ``/clock``), each into
   its own run directory (``DIR/healthy``, ``DIR/orthosis``: bag, timeseries, summary), with the
   stance inputs (``--stance``: the foot's load from the force plates and the hip's motion in
   the plant) and the recording's own subject (``DIR/subject.yaml``: ``knee subject`` on the
   recording itself, its PROCESSING body mass, height and leg measurements and its joint
   centres' mean thigh and shank lengths).  A recording without force plates for the side runs
   without the stance inputs, one without the PROCESSING values with the reference subject;
   the demo says so;
2. ``knee report`` on each, the orthosis one compared against the healthy one;
3. a summary table printed, and ``DIR/summary.json`` holding both runs' summaries.

``DIR`` defaults to ``out/demo``; when that exists already the demo writes ``out/demo-2``,
``out/demo-3``, ... (a run never overwrites an earlier one).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from knee_bringup import launcher, report
from knee_bringup.fitting.subject import subject_from_static, write_subject
from knee_bringup.metrics import KNEE_ERROR_ROWS

HELP = 'run the whole ROS graph on the bundled walking recording in healthy and orthosis mode'

#: where the demo writes by default (the contract's ``out/demo/``)
DEFAULT_OUT = Path('out') / 'demo'
MODES = ('healthy', 'orthosis')

#: rows of the printed summary: (summary.json key, label, format)
SUMMARY_ROWS: tuple[tuple[str, str, str], ...] = (
    ('cycles', 'full gait cycles', '{:d}'),
    ('body_mass_kg', "model subject's body mass [kg]", '{:.1f}'),
    ('quadriceps_strength', 'quadriceps strength [of healthy]', '{:.2f}'),
    *((key, f'{label} [deg]', '{:.2f}') for label, key in KNEE_ERROR_ROWS),
    ('commands_total', 'commands', '{:d}'),
    ('commands_out_of_limits', 'commands out of limits', '{:d}'),
    ('solver_failures', 'solver failures', '{:d}'),
    ('solve_time_ms_p50', 'solve time p50 [ms]', '{:.3f}'),
    ('solve_time_ms_p99', 'solve time p99 [ms]', '{:.3f}'),
    ('quadriceps_tension_peak_bw', 'quadriceps tension peak [BW]', '{:.2f}'),
    ('contact_force_peak_bw', 'tibiofemoral contact peak [BW]', '{:.2f}'),
    ('acl_tension_peak_n', 'ACL tension peak [N]', '{:.1f}'),
    ('knee_moment_rmse_nm_per_kg', 'knee moment RMSE vs inv. dynamics [N m/kg]', '{:.3f}'),
    ('strap_force_peak_n', 'strap force peak [N]', '{:.1f}'),
    ('screw_force_peak_n', 'screw force peak [N]', '{:.1f}'),
    ('motor_torque_peak_nm', 'motor torque peak [N m]', '{:.3f}'),
    ('motor_torque_rms_nm', 'motor RMS torque [N m]', '{:.3f}'),
    ('motor_power_peak_w', 'motor power peak [W]', '{:.0f}'),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``knee demo`` options."""
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help=f'demo directory (default {DEFAULT_OUT}, or the next free '
                             f'{DEFAULT_OUT}-N)')
    parser.add_argument('--input', type=Path, default=None, metavar='FILE',
                        help='recording (default: the bundled vicon-pig-walk C3D)')
    parser.add_argument('--side', choices=('left', 'right'), default='left',
                        help='knee of the recording to simulate (default left)')
    parser.add_argument('--subject', type=Path, default=None, metavar='FILE',
                        help="subject file (`knee subject`; default: the recording's own, from "
                             'its PROCESSING values and joint centres)')
    parser.add_argument('--no-stance', action='store_true',
                        help='without the ground loads: stance simulated as a leg swinging in '
                             'the air (default: the force plates\' load and the hip motion)')
    parser.add_argument('--no-animation', action='store_true',
                        help='skip the GIF animation in the reports')


def free_out_dir(requested: Path | None) -> Path:
    """The demo directory: ``requested`` (must not exist) or the first free default."""
    if requested is not None:
        if requested.exists():
            raise FileExistsError(f'{requested}: output directory exists already, not overwriting')
        return requested
    candidate, n = DEFAULT_OUT, 1
    while candidate.exists():
        n += 1
        candidate = DEFAULT_OUT.with_name(f'{DEFAULT_OUT.name}-{n}')
    return candidate


def _sub_args(add: Callable[[argparse.ArgumentParser], None], argv: list[str]) -> argparse.Namespace:
    """Parse ``argv`` with a subcommand's own ``add_arguments`` (its defaults included)."""
    parser = argparse.ArgumentParser()
    add(parser)
    return parser.parse_args(argv)


def recording_setup(input_path: Path | None, side: str, out: Path, want_stance: bool,
                    subject: Path | None) -> tuple[list[str], list[str]]:
    """The ``knee launch`` options the demo adds for a recording (``--stance``, ``--subject``)
    and the notes to print where it cannot: the recording's own subject is written to
    ``out/subject.yaml`` when ``subject`` is not given and the recording has the PROCESSING
    values (else the reference subject); ``--stance`` when asked for and the recording has the
    kinetics of ``side`` (force plates)."""
    from knee_mocap.kinetics import compute_kinetics
    from knee_mocap.recording import load_recording
    path = launcher.bundled_input() if input_path is None else input_path
    rec = load_recording(path)
    argv: list[str] = []
    notes: list[str] = []
    if subject is None:
        try:
            own = subject_from_static(rec, name=Path(path).stem)
        except ValueError as exc:
            notes.append(f"{exc}: the reference subject is used (give one with --subject)")
        else:
            subject = write_subject(own, out / 'subject.yaml')
            notes.append(f"the recording's own subject ({own.body_mass_kg:g} kg, {own.height_m:g} m) "
                         f'-> {subject}')
    if subject is not None:
        argv += ['--subject', str(subject)]
    if want_stance:
        try:
            sides = compute_kinetics(rec).joints.sides
        except ValueError as exc:
            sides, why = (), str(exc)
        else:
            why = f'{path}: no kinetics for the {side} side (force plates)'
        if side in sides:
            argv.append('--stance')
        else:
            notes.append(f'{why}: stance is simulated without the ground loads')
    return argv, notes


def format_summary(summaries: dict[str, dict]) -> str:
    """The printed table: one row per quantity, one column per mode."""
    modes = list(summaries)
    width = max(len(label) for _, label, _ in SUMMARY_ROWS) + 2
    lines = [' ' * width + ''.join(f'{m:>12}' for m in modes)]
    for key, label, fmt in SUMMARY_ROWS:
        cells = []
        for m in modes:
            value = summaries[m].get(key)
            cells.append(f'{"-":>12}' if value is None else f'{fmt.format(value):>12}')
        lines.append(f'{label:<{width}}' + ''.join(cells))
    for m in modes:
        drive = summaries[m].get('drive')
        if isinstance(drive, dict):
            binding = ', '.join(drive.get('binding') or []) or 'none'
            lines.append(f'{m}: drive limits that bind: {binding} (report: the drive section)')
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Run both modes through the ROS graph, report, print the summary."""
    out = free_out_dir(args.out).absolute()
    out.mkdir(parents=True)
    started = time.monotonic()
    try:
        extra, notes = recording_setup(args.input, args.side, out, not args.no_stance, args.subject)
    except BaseException:
        if not any(out.iterdir()):
            out.rmdir()                # a bad recording leaves no empty demo directory behind
        raise
    for note in notes:
        print(f'knee demo: {note}', file=sys.stderr, flush=True)
    summaries: dict[str, dict] = {}
    for mode in MODES:
        run_dir = out / mode
        argv = ['--mode', mode, '--out', str(run_dir), '--side', args.side, *extra]
        if args.input is not None:
            argv += ['--input', str(args.input)]
        print(f'knee demo: launching the {mode} graph -> {run_dir}', file=sys.stderr, flush=True)
        status = launcher.run(_sub_args(launcher.add_arguments, argv))
        if status != 0:
            print(f'knee demo: the {mode} run failed (exit {status}); its files are in {run_dir}',
                  file=sys.stderr)
            return status
        summaries[mode] = json.loads((run_dir / 'summary.json').read_text(encoding='utf-8'))
    for mode in MODES:
        argv = [str(out / mode)]
        if mode != MODES[0]:
            argv += ['--compare', str(out / MODES[0])]
        if args.no_animation:
            argv.append('--no-animation')
        report.run(_sub_args(report.add_arguments, argv))
    (out / 'summary.json').write_text(json.dumps(summaries, indent=2) + '\n', encoding='utf-8')
    print(f'\nknee demo: {summaries[MODES[0]].get("input", "")}, '
          f'{summaries[MODES[0]].get("side", args.side)} knee, '
          f'{time.monotonic() - started:.0f} s')
    print(format_summary(summaries))
    print(f'\nknee demo: results in {out} (reports: {out}/healthy/{report.REPORT_DIRNAME}/report.md, '
          f'{out}/orthosis/{report.REPORT_DIRNAME}/report.md)')
    return 0

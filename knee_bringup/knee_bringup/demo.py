"""``knee demo``: the whole ROS graph on the bundled walking recording, both modes, one report.

    knee demo [--out DIR] [--input FILE] [--side left|right]
              [--subject FILE | --reference-subject] [--stance | --no-stance] [--no-animation]

1. ``knee launch --mode healthy`` then ``knee launch --mode orthosis`` on the bundled
   vicon-pig-walk recording (separate processes on real DDS, fast mode on ``/clock``), each into
   its own run directory (``DIR/healthy``, ``DIR/orthosis``: bag, timeseries, summary), with
   what ``knee launch`` takes from the recording by default (:mod:`knee_bringup.run_inputs`):
   the ground loads (the foot's load from the force plates and the hip's motion in the plant)
   and the recording's own subject (``RUN/subject.yaml``: ``knee subject`` on the recording
   itself).  A recording without force plates for the side runs without the ground loads, one
   without the PROCESSING values with the reference subject; the launch says so;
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

from knee_bringup import launcher, report, run_inputs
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
    run_inputs.add_arguments(parser)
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


def pass_through(args: argparse.Namespace) -> list[str]:
    """The demo's options that ``knee launch`` takes as they are (recording, side, subject,
    ground loads)."""
    argv = ['--side', args.side]
    if args.input is not None:
        argv += ['--input', str(args.input)]
    if args.subject is not None:
        argv += ['--subject', str(args.subject)]
    if args.reference_subject:
        argv.append('--reference-subject')
    if args.stance is not None:
        argv.append('--stance' if args.stance else '--no-stance')
    return argv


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
    started = time.monotonic()
    input_path = (args.input or launcher.bundled_input()).expanduser().absolute()
    if not input_path.is_file():
        raise FileNotFoundError(f'{input_path}: input recording does not exist')
    # the subject and the ground loads, once for both modes; a bad recording or subject file
    # stops here, in one line, before the demo directory exists
    inputs = launcher.graph_inputs(_sub_args(launcher.add_arguments, pass_through(args)), input_path)
    out.mkdir(parents=True)
    extra = pass_through(args)
    summaries: dict[str, dict] = {}
    for mode in MODES:
        run_dir = out / mode
        argv = ['--mode', mode, '--out', str(run_dir), *extra]
        print(f'knee demo: launching the {mode} graph -> {run_dir}', file=sys.stderr, flush=True)
        try:
            status = launcher.run(_sub_args(launcher.add_arguments, argv), inputs)
        except BaseException:
            if not any(out.iterdir()):
                out.rmdir()            # a bad recording leaves no empty demo directory behind
            raise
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

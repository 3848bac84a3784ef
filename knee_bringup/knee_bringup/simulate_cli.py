"""``knee simulate``: the offline closed loop (mocap -> MPC -> plant, no DDS).

Dispatched by ``knee_bringup.cli``; see :func:`knee_orthosis_ctrl.closed_loop.simulate`.  The
subject and the ground loads are the recording's own by default, as in ``knee launch`` and
``knee demo`` (:mod:`knee_bringup.run_inputs`).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from knee_bringup import run_inputs
from knee_orthosis_ctrl.params import MODES, SIDES

HELP = ('offline closed loop: mocap recording -> MPC controller -> knee model plant, in one '
        'process (deterministic); writes a run directory')

#: summary keys printed after a run.
_PRINTED = ('mode', 'subject', 'side', 'cycles', 'knee_rmse_deg', 'knee_max_abs_error_deg', 'commands_total',
            'commands_out_of_limits', 'solver_failures', 'solve_time_ms_p50', 'solve_time_ms_p99',
            'strap_force_peak_n', 'screw_force_peak_n', 'motor_torque_peak_nm',
            'acl_tension_peak_n')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``knee simulate``."""
    parser.add_argument('--mode', choices=MODES, default='healthy',
                        help='healthy: MPC commands the quadriceps length; orthosis: the passive '
                             'knee moved by the orthosis, MPC commands the ball-screw length; '
                             "assist: the patient's own muscles (quadriceps_strength of the "
                             'model_node parameters) follow the recorded movement and the MPC '
                             'commands the ball screw to supply the rest')
    parser.add_argument('--input', type=Path, default=None,
                        help='mocap recording (C3D, CSV, TRC, ...); default: the bundled '
                             'vicon-pig-walk PiG_Motion3_FF.c3d')
    parser.add_argument('--out', type=Path, required=True,
                        help='run directory to create (refused if it exists)')
    parser.add_argument('--side', choices=SIDES, default='left', help='knee to follow')
    parser.add_argument('--params', type=Path, default=None,
                        help='YAML with controller_node and/or model_node ros__parameters')
    run_inputs.add_arguments(parser)
    parser.add_argument('--no-compile', action='store_true',
                        help='evaluate the MPC and the plant with the casadi virtual machine (no C compiler)')


def run(args: argparse.Namespace) -> int:
    """Run the closed loop and print the summary."""
    from knee_mocap.recording import bundled_recording
    from knee_orthosis_ctrl.closed_loop import simulate
    input_path = args.input if args.input is not None else bundled_recording()
    if not Path(input_path).is_file():
        raise FileNotFoundError(f'{input_path}: input recording not found')
    if Path(args.out).exists():
        raise FileExistsError(f'{args.out}: output directory exists (refusing to overwrite)')
    inputs = run_inputs.inputs_from_args(args, Path(input_path))
    for note in inputs.notes:
        print(f'knee simulate: {note}', file=sys.stderr, flush=True)
    result = simulate(args.mode, input_path, args.out, side=args.side, params_path=args.params,
                      compile=not args.no_compile, subject=inputs.subject(),
                      stance=inputs.stance)
    shown = {k: result.summary[k] for k in _PRINTED if k in result.summary}
    shown['limits_binding'] = {k: v['fraction_of_steps']
                               for k, v in result.summary['limits_binding'].items()}
    print(json.dumps(shown, indent=2))
    print(f'run directory: {result.out_dir}')
    return 0

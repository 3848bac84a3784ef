"""The `knee` command line: one console command, one subcommand per task.

Each subcommand lives in the package that owns its work, as a module exposing

    HELP: str                                   one-line description
    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int        exit code

so this module only dispatches.  Bad input raises ``ValueError`` or ``OSError`` (or a subclass)
with a message naming the file, field or frame; it is printed as one line and the command exits
with status 2 (``--debug`` shows the traceback instead).  Ctrl-C or SIGTERM at any moment, the
subcommand's imports included, is one line ``knee NAME: interrupted`` and status 130 / 143.
"""
from __future__ import annotations

import _signal  # the C module (no Python code to import): the handlers go in before anything
import sys

#: stop signals that came before :func:`main` took over (the command's own imports).
_EARLY: list[int] = []


def _early_stop(signum: int, frame: object) -> None:
    _EARLY.append(signum)


if __name__ == '__main__' or sys.argv[0].endswith('knee'):       # run as the knee command
    for _sig in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(_sig, _early_stop)

import argparse  # noqa: E402  (after the handlers: a Ctrl-C during these imports is one line too)
import importlib  # noqa: E402
import signal  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from types import FrameType  # noqa: E402

#: subcommand -> module implementing it (imported only when the subcommand runs).
SUBCOMMANDS: dict[str, str] = {
    'demo': 'knee_bringup.demo',
    'angles': 'knee_mocap.angles_cli',
    'kinetics': 'knee_mocap.kinetics_cli',
    'kinematics': 'knee_model.kinematics_cli',
    'simulate': 'knee_bringup.simulate_cli',
    'launch': 'knee_bringup.launcher',
    'replay': 'knee_bringup.replay',
    'report': 'knee_bringup.report',
    'subject': 'knee_bringup.subject_cli',
    'fit': 'knee_bringup.fit_cli',
}

#: one-line help shown by ``knee --help`` without importing the (heavy) modules.
SUMMARIES: dict[str, str] = {
    'demo': 'run the whole ROS graph on the bundled walking recording, healthy and orthosis mode',
    'angles': 'marker or accelerometer recording -> knee angles CSV and gait events',
    'kinetics': 'force plates + markers -> knee, ankle, hip moments and powers (inverse dynamics)',
    'kinematics': 'knee linkage kinematics sweep as CSV',
    'simulate': 'offline closed loop (mocap -> MPC -> plant, no DDS)',
    'launch': 'start the ROS graph as separate processes and record a bag',
    'replay': 'publish a recorded bag (rate, loop, start offset, /clock)',
    'report': 'plots and tables from a run directory',
    'subject': 'subject parameters (subject.yaml) from a static calibration trial',
    'fit': 'orthosis fitting study: evaluate, optimise and rank designs for a patient',
}


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM (a subclass, so that CPython, seeing a plain ``KeyboardInterrupt`` pass
    through an extension module's code, does not end the process by SIGINT after the command has
    handled it: the exit status stays 130 / 143)."""


class _StopSignal:
    """SIGINT / SIGTERM handler: interrupts (exit status 128 + the signal)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum
        raise Interrupted


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='knee',
        description='Knee + active orthosis simulation: mocap, linkage model, MPC, ROS 2 graph.')
    parser.add_argument('--debug', action='store_true', help='show tracebacks on errors')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, summary in SUMMARIES.items():
        sub.add_parser(name, help=summary, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    debug = '--debug' in argv
    argv = [a for a in argv if a != '--debug']
    if not argv or argv[0] in ('-h', '--help') or argv[0] not in SUBCOMMANDS:
        if argv and argv[0] not in ('-h', '--help'):
            parser.print_usage(sys.stderr)
            print(f"knee: error: unknown command '{argv[0]}' (choose from {', '.join(SUBCOMMANDS)})",
                  file=sys.stderr)
            return 2
        parser.print_help()
        return 0
    name = argv[0]
    stop = _StopSignal()
    # Ctrl-C and SIGTERM from the first moment (the subcommand's import included); a subcommand
    # that handles the signals itself (knee launch, replay) installs its own while it runs
    taken = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) in (signal.SIG_DFL, signal.default_int_handler, _early_stop):
            taken[sig] = signal.signal(sig, stop)
    try:
        if _EARLY:
            stop.signum = _EARLY[0]
            raise Interrupted
        module = importlib.import_module(SUBCOMMANDS[name])
        sub = argparse.ArgumentParser(prog=f'knee {name}', description=module.HELP)
        module.add_arguments(sub)
        args = sub.parse_args(argv[1:])
        args.debug = debug
        if stop.signum is not None:
            # the stop came during the imports and was raised where it was swallowed (a
            # library's bare ``except``, or a finalizer, where Python only prints it): the
            # command still stops (a CI run once went on to a complete run after a SIGTERM)
            raise Interrupted
        return int(module.run(args) or 0)
    except (KeyboardInterrupt, ImportError) as exc:
        # a stop that landed inside an extension module's initialisation comes out as
        # ImportError('initialization failed') (scipy's HiGHS bindings, in a CI run); an
        # ImportError without a stop is a real one
        if isinstance(exc, ImportError) and stop.signum is None:
            raise
        print(f'knee {name}: interrupted', file=sys.stderr)
        return 128 + (stop.signum or signal.SIGINT)
    except (ValueError, OSError, KeyError) as exc:
        if debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'knee {name}: error: {msg}', file=sys.stderr)
        return 2
    finally:
        for sig, handler in taken.items():
            signal.signal(sig, handler)


if __name__ == '__main__':
    sys.exit(main())

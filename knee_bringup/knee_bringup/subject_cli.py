"""`knee subject STATIC.c3d [--out subject.yaml]`: subject parameters from a static trial.

Body mass, height, leg lengths, knee and ankle widths from the C3D PROCESSING group; thigh and
shank lengths from the Plug-in Gait joint centres of the static trial
(:mod:`knee_bringup.fitting.subject`).  A missing value is asked for by name when stdin is a
terminal; otherwise the command fails with a one-line error naming it (nothing is guessed).
The file (format: :mod:`knee_model.subject`) is read by every later command: ``knee simulate``,
``knee angles`` and ``knee fit`` take ``--subject subject.yaml``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from knee_bringup.fitting.subject import SubjectFileError, subject_from_static, write_subject
from knee_mocap.recording import load_recording
from knee_mocap.subject import SubjectError, ask_positive

HELP = ('subject parameters (subject.yaml) from a static calibration trial: body mass, height, '
        'thigh and shank lengths from joint centres, knee and ankle widths')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('static', metavar='STATIC.c3d', help='static (calibration) trial')
    parser.add_argument('--out', default='subject.yaml',
                        help='subject file to write (default subject.yaml; never overwritten)')
    parser.add_argument('--name', default=None, help='subject name (default: the file stem)')


def ask_tty(field: str, prompt: str) -> float:
    """Ask a person for a missing value on the terminal; units as the prompt says (kg or mm),
    returned in the PROCESSING unit (mm for lengths, kg for mass)."""
    try:
        return ask_positive(prompt, field)
    except SubjectError as exc:
        raise SubjectFileError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists():
        raise FileExistsError(f'{out}: exists; not overwritten (choose another --out)')
    rec = load_recording(args.static)
    ask = ask_tty if sys.stdin.isatty() else None
    subject = subject_from_static(rec, ask=ask, name=args.name)
    write_subject(subject, out)
    for side in ('left', 'right'):
        leg = subject.leg(side)
        print(f'{side}: thigh {1e3 * leg.thigh_length_m:.1f} mm, shank {1e3 * leg.shank_length_m:.1f} mm, '
              f'knee width {1e3 * leg.knee_width_m:.0f} mm, ankle width {1e3 * leg.ankle_width_m:.0f} mm')
    print(f'body mass {subject.body_mass_kg:g} kg, height {subject.height_m:g} m -> {out}')
    print(f'use it with: knee simulate|angles|fit ... --subject {out}')
    return 0

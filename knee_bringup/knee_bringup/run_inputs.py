"""What a run takes from its recording by default: the subject and the ground loads.

``knee demo``, ``knee launch`` and ``knee simulate`` share these options and this resolution
(:func:`resolve_run_inputs`):

* the subject: ``--subject FILE`` (a ``knee subject`` file), ``--reference-subject`` (the model's
  reference subject, ``knee_model/config``), else the recording's own: ``knee subject`` on the
  recording itself, its PROCESSING body mass, height and leg measurements and its joint centres'
  mean thigh and shank lengths, written into the run directory
  (``knee_model.subject.RUN_SUBJECT_FILE``, recorded by ``run_subject_record``).  A
  recording without the PROCESSING values runs with the reference subject and says so;
* the ground loads: ``--stance`` (required: a recording without the side's kinetics is an error),
  ``--no-stance`` (stance simulated as a leg swinging in the air), else the foot's load from the
  force plates and the hip's motion in the plant when the recording has the side's kinetics,
  without them (and a note saying so) when it has none.

The notes are one line each, naming the file and what it lacked; the caller prints them.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from knee_model.subject import Subject


@dataclass(frozen=True)
class RunInputs:
    """The resolved subject and ground loads of one run on one recording and side."""

    #: ``--subject FILE`` as given (None: the recording's own or the reference subject).
    subject_file: Path | None
    #: the recording's own subject, to be written to ``RUN_SUBJECT_FILE`` in the run directory.
    own_subject: Subject | None
    #: the foot's load and the hip's motion in the plant and the MPC's preview.
    stance: bool
    #: why a default could not be had (one line each).
    notes: tuple[str, ...] = ()

    def describe(self, run_dir: Path) -> str:
        """One line: the run's subject and whether it has the ground loads."""
        if self.subject_file is not None:
            who = f'subject {self.subject_file}'
        elif self.own_subject is not None:
            from knee_model.subject import RUN_SUBJECT_FILE
            who = (f"the recording's own subject ({self.own_subject.body_mass_kg:g} kg, "
                   f'{self.own_subject.height_m:g} m) -> {run_dir / RUN_SUBJECT_FILE}')
        else:
            who = 'the reference subject'
        loads = ('the ground loads from the force plates' if self.stance
                 else 'no ground loads (the leg in the air)')
        return f'{who}; {loads}'

    def subject(self) -> Subject | Path | None:
        """The subject as the run's model builders take it (None: the reference subject)."""
        return self.subject_file if self.subject_file is not None else self.own_subject


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--subject FILE`` | ``--reference-subject``, ``--stance`` | ``--no-stance``."""
    who = parser.add_mutually_exclusive_group()
    who.add_argument('--subject', type=Path, default=None, metavar='FILE',
                     help='subject file (`knee subject`): the knee model (plant and the MPC\'s '
                          'prediction) personalised to it; --params model_node fields win '
                          "(default: the recording's own, from its PROCESSING values and joint "
                          'centres, written to RUN/subject.yaml)')
    who.add_argument('--reference-subject', action='store_true',
                     help="the model's reference subject instead of the recording's own")
    loads = parser.add_mutually_exclusive_group()
    loads.add_argument('--stance', action='store_true', default=None,
                       help="require the ground loads: the foot's load at the ankle (force plates "
                            "through the foot's inverse dynamics) and the hip's motion in the "
                            "plant and the MPC's preview; a recording without the side's force "
                            'plates is an error (default: with them when the recording has them)')
    loads.add_argument('--no-stance', dest='stance', action='store_false',
                       help='without the ground loads: stance simulated as a leg swinging in '
                            'the air, the femur turning about a hip fixed in the lab')


def resolve_run_inputs(input_path: Path, side: str, subject_file: Path | None = None,
                       reference_subject: bool = False, stance: bool | None = None,
                       graph: bool = False) -> RunInputs:
    """The run's subject and ground loads (module doc).  ``stance``: None the default (with the
    loads where the recording has them), True required, False without.  The kinetics are those
    the run computes: offline with the subject's Plug-in Gait measurements (its body mass), as
    ``knee_orthosis_ctrl.closed_loop.recorded_reference`` does; in the ROS graph (``graph``)
    from the recording's own PROCESSING values, as the mocap node and the controller's preview
    compute them.  Raises ``ValueError`` naming the
    file when ``stance`` is True and the recording has no kinetics for ``side``; the recording's
    and the subject file's own errors as their loaders raise them."""
    from knee_mocap.accel import is_accelerometer_log
    if is_accelerometer_log(input_path):
        # an accelerometer log: no markers to make a subject from, no force plates
        if stance:
            raise ValueError(f'{input_path}: an accelerometer log has no force plates: '
                             '--stance needs them')
        lacks = []
        if subject_file is None and not reference_subject:
            lacks.append(f'{input_path}: an accelerometer log has no PROCESSING values: the '
                         'reference subject is used (give one with --subject)')
        if stance is None:
            lacks.append(f'{input_path}: an accelerometer log has no force plates: stance is '
                         'simulated without the ground loads')
        return RunInputs(subject_file, None, False, tuple(lacks))
    from knee_mocap.recording import load_recording
    notes: list[str] = []
    own: Subject | None = None
    rec = load_recording(input_path)
    if subject_file is None and not reference_subject:
        from knee_bringup.fitting.subject import subject_from_static
        try:
            own = subject_from_static(rec, name=Path(input_path).stem)
        except ValueError as exc:
            notes.append(f'{exc}: the reference subject is used (give one with --subject)')
    if stance is False:
        return RunInputs(subject_file, own, False, tuple(notes))
    loads, why = _ground_loads(rec, Path(input_path), side,
                               None if graph else subject_file or own)
    if loads and why:
        notes.append(why)                  # with the loads, but some of the cycles lack them
    elif not loads:
        if stance:
            raise ValueError(f'{why}: --stance needs them (--no-stance: the leg in the air)')
        notes.append(f'{why}: stance is simulated without the ground loads')
    return RunInputs(subject_file, own, loads, tuple(notes))


def _ground_loads(rec: Any, input_path: Path, side: str, subject: Subject | str | Path | None
                  ) -> tuple[bool, str]:
    """Whether the recording gives the foot's load of ``side`` (its kinetics, with ``subject``'s
    measurements), and what it lacks: why not, or, where it does, the frames of the side's full
    gait cycles whose load is unknown (a stance off the plates, a contact the plates left out),
    which the plant gets as 0."""
    from knee_mocap.events import detect_events, full_cycles
    from knee_mocap.kinetics import compute_kinetics
    from knee_model.inputs import ankle_load_shank
    from knee_model.subject import as_subject
    from knee_orthosis_ctrl.closed_loop import recording_subject
    subj = None if subject is None else as_subject(subject)
    try:
        kinetics = compute_kinetics(rec, recording_subject(subj).get('subject'))
    except ValueError as exc:
        return False, str(exc)
    if side not in kinetics.joints.sides:
        return False, f'{input_path}: no kinetics for the {side} side (force plates)'
    _, known = ankle_load_shank(kinetics, side)
    t = np.asarray(rec.time_s, dtype=float)
    events = list(rec.events) if rec.events else list(detect_events(rec))
    in_cycles = np.zeros(t.size, dtype=bool)
    for a, b in full_cycles(events, side):
        in_cycles |= (t >= a) & (t < b)
    unknown = int((in_cycles & ~known).sum())
    if unknown == 0:
        return True, ''
    return True, (f"{input_path}: the {side} foot's load is unknown in {unknown} of the "
                  f'{int(in_cycles.sum())} frames of its full gait cycles (a stance off the '
                  'plates, or a contact the plates left out): the plant gets 0 there')


def inputs_from_args(args: argparse.Namespace, input_path: Path,
                     loads_by_default: bool = True, graph: bool = False) -> RunInputs:
    """:func:`resolve_run_inputs` for the options of :func:`add_arguments` (and ``--side``);
    ``loads_by_default`` False: without the ground loads unless ``--stance`` asks for them;
    ``graph``: as the ROS graph computes the kinetics."""
    subject = getattr(args, 'subject', None)
    stance = getattr(args, 'stance', None)
    return resolve_run_inputs(input_path, args.side,
                              None if subject is None else subject.expanduser().absolute(),
                              bool(getattr(args, 'reference_subject', False)),
                              False if stance is None and not loads_by_default else stance,
                              graph)

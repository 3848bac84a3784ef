"""Subject (patient) parameters from a static trial; the data model is :mod:`knee_model.subject`.

Pure core module (no rclpy).  ``knee subject STATIC.c3d`` (:mod:`knee_bringup.subject_cli`) uses
:func:`subject_from_static`; every later command (``knee simulate``, ``knee angles``, ``knee fit``)
reads the one subject file format of :mod:`knee_model.subject`.  The names of that module
(``Leg``, ``load_subject``, ``write_subject``, ``SubjectFileError`` ...) stay importable from here;
:class:`Subject` here is knee_model's with the Plug-in Gait adapter the fitting study needs
(:meth:`Subject.pig_measurements`, knee_mocap).

What is measured and how:

* body mass, height, leg lengths, knee and ankle widths, inter-ASIS and ASIS-trochanter distances,
  tibial torsion and thigh rotation come from the C3D PROCESSING group (Vicon names ``Bodymass``,
  ``Height``, ``LKneeWidth`` ..., millimetres and degrees); a required value that is missing
  (absent or <= 0, Vicon's "not measured") is asked for by name through the ``ask`` callback,
  never guessed;
* thigh and shank lengths are the mean distances hip joint centre - knee joint centre and knee -
  ankle joint centre over the static trial, with the Plug-in Gait joint centres of
  :func:`knee_mocap.pig.reconstruct` (Davis hip regression, chord function);
* the knee linkage and inertias are scaled from them by :meth:`knee_model.params.KneeParams.personalised`
  (Winter 2009, ANCHORS.md), then femur and tibia lengths set to the measured ones
  (:meth:`knee_model.subject.Subject.knee_params`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

import knee_model.subject as model_subject
from knee_mocap.pig import reconstruct
from knee_mocap.recording import Recording
from knee_mocap.subject import SubjectMeasurements, from_processing, measurements_from_subject_file
from knee_model.subject import (RANGES, SIDES, SUBJECT_KEY, Leg, SubjectFileError, check_range,
                                model_node_overrides, subject_knee_params, write_subject)

__all__ = ['AskFn', 'Leg', 'REQUIRED_PROCESSING', 'RANGES', 'SIDES', 'SUBJECT_KEY', 'Subject',
           'SubjectFileError', 'check_range', 'complete_processing', 'load_subject',
           'model_node_overrides', 'subject_from_static', 'subject_knee_params', 'write_subject']

#: PROCESSING values the subject needs: Vicon name -> (our field, unit shown when asking).
REQUIRED_PROCESSING: dict[str, tuple[str, str]] = {
    'Bodymass': ('body_mass_kg', 'kg'),
    'Height': ('height_m', 'mm'),
    'LLegLength': ('left.leg_length_m', 'mm'),
    'RLegLength': ('right.leg_length_m', 'mm'),
    'LKneeWidth': ('left.knee_width_m', 'mm'),
    'RKneeWidth': ('right.knee_width_m', 'mm'),
    'LAnkleWidth': ('left.ankle_width_m', 'mm'),
    'RAnkleWidth': ('right.ankle_width_m', 'mm'),
}


@dataclass(frozen=True)
class Subject(model_subject.Subject):
    """:class:`knee_model.subject.Subject` with the Plug-in Gait adapter (knee_mocap)."""

    def pig_measurements(self) -> SubjectMeasurements:
        """Plug-in Gait measurements for the knee-angle reconstruction: what ``knee angles
        --subject`` reads from this subject's file (:func:`knee_mocap.subject.measurements_from_subject_file`)."""
        return measurements_from_subject_file(self.as_yaml_dict(), f'subject {self.name!r}')


def load_subject(path: str | Path) -> Subject:
    """Read a subject YAML written by ``knee subject`` (:func:`knee_model.subject.load_subject`)."""
    return model_subject.load_subject(path, cls=Subject)


AskFn = Callable[[str, str], float]
"""``ask(field, prompt) -> value``: obtains a missing value from a person, in the PROCESSING unit
named in the prompt (kg for mass, mm for lengths)."""


def complete_processing(values: Mapping[str, float], source: str, ask: AskFn | None) -> dict[str, float]:
    """PROCESSING values with every :data:`REQUIRED_PROCESSING` entry present.

    A missing or non-positive value is obtained from ``ask`` (its field name and unit in the
    prompt); without ``ask`` a :class:`SubjectFileError` names the first missing field."""
    out = {k: float(v) for k, v in values.items()}
    for vicon, (field, unit) in REQUIRED_PROCESSING.items():
        v = out.get(vicon)
        if v is not None and math.isfinite(v) and v > 0:
            continue
        if ask is None:
            raise SubjectFileError(f"{source}: subject value '{field}' (PROCESSING {vicon}) is missing; "
                                   f'run interactively or add it to the C3D')
        answer = float(ask(field, f'{field} ({unit}, PROCESSING {vicon} missing in {Path(source).name}): '))
        out[vicon] = answer
    return out


def _mean_distance(a: np.ndarray, b: np.ndarray) -> float:
    d = np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1)
    d = d[np.isfinite(d)]
    return float(np.mean(d)) if d.size else math.nan


def subject_from_static(rec: Recording, ask: AskFn | None = None, name: str | None = None) -> Subject:
    """Subject from a static (calibration) trial and its PROCESSING values (see module doc)."""
    src = str(rec.path)
    proc = complete_processing(rec.subject or {}, src, ask)
    pig = from_processing(proc, source=f'{src} PROCESSING')
    limb = reconstruct(rec.markers, pig, SIDES)
    legs = {}
    for side in SIDES:
        thigh = _mean_distance(limb.hjc[side], limb.kjc[side])
        shank = _mean_distance(limb.kjc[side], limb.ajc[side])
        m = pig.side(side)
        legs[side] = Leg(leg_length_m=m.leg_length_m, knee_width_m=m.knee_width_m,
                         ankle_width_m=m.ankle_width_m,
                         thigh_length_m=check_range(f'{side}.thigh_length_m', thigh, src),
                         shank_length_m=check_range(f'{side}.shank_length_m', shank, src),
                         asis_trochanter_m=m.asis_trochanter_m,
                         tibial_torsion_rad=m.tibial_torsion_rad,
                         thigh_rotation_rad=m.thigh_rotation_rad)
    mass = check_range('body_mass_kg', float(proc['Bodymass']), src)
    height = check_range('height_m', float(proc['Height']) / 1000.0, src)
    return Subject(name=name or Path(src).stem, body_mass_kg=mass, height_m=height,
                   left=legs['left'], right=legs['right'], inter_asis_m=pig.inter_asis_m,
                   marker_diameter_m=pig.marker_diameter_m, source=Path(src).name,
                   static_trial=str(Path(src).resolve()))

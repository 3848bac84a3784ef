"""The subject (patient) file: one data model and one YAML format for every ``knee`` command.

Pure core module (no rclpy, no other project package).  ``knee subject STATIC.c3d --out
subject.yaml`` writes the file (``knee_bringup.subject_cli``, which measures the values from a
static trial); ``knee simulate --subject``, ``knee angles --subject`` and ``knee fit --subject``
read it.  The format (SI units, one top-level ``subject:`` mapping)::

    subject:
      name: PiG_Calibration3_FF
      body_mass_kg: 74.0
      height_m: 1.76
      left:  {leg_length_m: 0.92, knee_width_m: 0.102, ankle_width_m: 0.07,
              thigh_length_m: 0.43, shank_length_m: 0.41, asis_trochanter_m: 0.0699,
              tibial_torsion_rad: 0.0, thigh_rotation_rad: 0.0}
      right: {...}
      inter_asis_m: 0.245        # optional (null: measured from the ASIS markers)
      marker_diameter_m: 0.014   # optional (null: the Plug-in Gait default of knee_mocap)
      source: PiG_Calibration3_FF.c3d
      static_trial: PiG_Calibration3_FF.c3d   # optional: the static trial (cluster sets, CAST)

The Plug-in Gait fields (``leg_length_m``, ``knee_width_m``, ``ankle_width_m``,
``asis_trochanter_m``, ``tibial_torsion_rad``, ``thigh_rotation_rad``, ``inter_asis_m``,
``marker_diameter_m``) are what ``knee_mocap.subject`` reads from the same file for the knee
angles; ``thigh_length_m`` / ``shank_length_m`` with the body height and mass personalise the knee
model (:meth:`Subject.knee_params`): Winter 2009 scaling of the default parameters
(:meth:`knee_model.params.KneeParams.personalised`, ANCHORS.md "Anthropometry"), then the femur
and tibia lengths set to the measured ones.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, TypeVar

import yaml

from knee_model.params import (NODE_NAME, KneeParams, KneeParamsError, _section, default_params,
                               params_from_mapping, read_yaml)

SIDES: tuple[str, ...] = ('left', 'right')
#: top-level key of the subject file.
SUBJECT_KEY = 'subject'


#: the file a run writes its subject to when the subject was made from the recording itself.
RUN_SUBJECT_FILE = 'subject.yaml'
#: where a run's subject came from: a user's ``knee subject`` file, the recording itself (its
#: PROCESSING values and joint centres), or the model's reference subject (``knee_model/config``).
SUBJECT_ORIGINS = ('file', 'recording', 'reference')


def as_subject(subject: Subject | str | Path) -> Subject:
    """``subject`` itself, or the subject file it names loaded (:func:`load_subject`)."""
    return subject if isinstance(subject, Subject) else load_subject(subject)


def run_subject_record(subject: Subject | str | Path | None, run_dir: str | Path
                       ) -> dict[str, str | None]:
    """What a run's ``summary.json`` says of its subject: ``name``, ``file`` (absolute) and
    ``origin`` (:data:`SUBJECT_ORIGINS`).  A path is the user's file; a :class:`Subject` object is
    one made in memory -- the recording's own, as ``knee simulate`` and ``knee launch`` make it
    (a subject from a file is passed as its path) -- whose file is :data:`RUN_SUBJECT_FILE` in
    ``run_dir`` (written by the run); None is the reference subject."""
    if subject is None:
        return {'name': 'reference', 'file': None, 'origin': 'reference'}
    if isinstance(subject, Subject):
        return {'name': subject.name, 'file': str(Path(run_dir).absolute() / RUN_SUBJECT_FILE),
                'origin': 'recording'}
    return {'name': as_subject(subject).name, 'file': str(Path(subject).absolute()),
            'origin': 'file'}


class SubjectFileError(ValueError):
    """Bad or incomplete subject data: the message names the file and the field."""


#: plausible human ranges of the subject fields (SI), for one-line errors; fields not listed
#: (the torsions) are only required to be finite.
RANGES: dict[str, tuple[float, float]] = {
    'body_mass_kg': (10.0, 300.0), 'height_m': (0.5, 2.5), 'leg_length_m': (0.3, 1.5),
    'knee_width_m': (0.04, 0.25), 'ankle_width_m': (0.03, 0.2), 'thigh_length_m': (0.2, 0.7),
    'shank_length_m': (0.2, 0.7), 'asis_trochanter_m': (0.01, 0.3), 'inter_asis_m': (0.1, 0.5),
    'marker_diameter_m': (0.005, 0.04),
    'tibial_torsion_rad': (-math.pi, math.pi), 'thigh_rotation_rad': (-math.pi, math.pi),
}


@dataclass(frozen=True)
class Leg:
    """One leg's measurements (m, rad)."""

    leg_length_m: float
    knee_width_m: float
    ankle_width_m: float
    thigh_length_m: float
    shank_length_m: float
    asis_trochanter_m: float | None = None   # None: Davis regression from the leg length
    tibial_torsion_rad: float = 0.0
    thigh_rotation_rad: float = 0.0


@dataclass(frozen=True)
class Subject:
    """A patient (SI units): what every ``knee`` command personalises with."""

    name: str
    body_mass_kg: float
    height_m: float
    left: Leg
    right: Leg
    inter_asis_m: float | None = None        # None: measured from the ASIS markers
    marker_diameter_m: float | None = None   # None: the Plug-in Gait default (knee_mocap)
    source: str = ''
    #: the static trial a cluster marker set rebuilds its landmarks from (knee_mocap, CAST),
    #: absolute or relative to the subject file; None: none recorded
    static_trial: str | None = None

    def leg(self, side: str) -> Leg:
        """The measurements of ``side`` ('left' or 'right')."""
        if side not in SIDES:
            raise SubjectFileError(f"side must be 'left' or 'right', got {side!r}")
        return self.left if side == 'left' else self.right

    def knee_params(self, side: str, base: KneeParams | None = None) -> KneeParams:
        """The knee model personalised to this subject: Winter scaling of ``base`` (default: the
        package's knee_model.yaml) by height and mass, with the measured femur (thigh) and tibia
        (shank) lengths of ``side``."""
        b = base if base is not None else default_params()
        leg = self.leg(side)
        try:
            return b.personalised(self.height_m, self.body_mass_kg).replace(
                femur_length_m=leg.thigh_length_m, tibia_length_m=leg.shank_length_m)
        except KneeParamsError as exc:
            raise SubjectFileError(f'subject {self.name!r} ({side}): {exc}') from None

    def as_yaml_dict(self) -> dict[str, Any]:
        """The file's document (``{'subject': {...}}``)."""
        return {SUBJECT_KEY: dataclasses.asdict(self)}

    def key_dict(self) -> dict[str, Any]:
        """What identifies the subject physically (no name or source), for result keys."""
        d = dataclasses.asdict(self)
        d.pop('name')
        d.pop('source')
        d.pop('static_trial')
        return d


def check_range(field: str, value: float, source: str) -> float:
    """``value`` if finite and inside :data:`RANGES` of the field's last name part, else a
    :class:`SubjectFileError` naming ``source`` and ``field``."""
    leaf = field.split('.')[-1]
    lo, hi = RANGES.get(leaf, (-math.inf, math.inf))
    if not (math.isfinite(value) and lo <= value <= hi):
        raise SubjectFileError(f"{source}: field '{field}' = {value!r} outside [{lo}, {hi}]")
    return value


def write_subject(subject: Subject, path: str | Path) -> Path:
    """Write the subject YAML (refuses to overwrite an existing file)."""
    p = Path(path)
    if p.exists():
        raise FileExistsError(f'{p}: exists; not overwritten (choose another --out)')
    text = ('# Subject parameters (knee subject); SI units.  Read by knee simulate, knee angles,\n'
            '# knee fit (--subject).  thigh/shank lengths: Plug-in Gait joint centres.\n')
    p.write_text(text + yaml.safe_dump(subject.as_yaml_dict(), sort_keys=False), encoding='utf-8')
    return p


_LEG_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Leg))
_LEG_OPTIONAL = {f.name for f in dataclasses.fields(Leg)
                 if f.default is not dataclasses.MISSING}
_TOP_FIELDS = {f.name for f in dataclasses.fields(Subject)} - set(SIDES)

S = TypeVar('S', bound=Subject)


def subject_from_mapping(d: Mapping[str, Any], source: str,
                         cls: type[S] = Subject) -> S:  # type: ignore[assignment]
    """A :class:`Subject` (or subclass ``cls``) from the ``subject:`` mapping; one-line errors
    naming ``source`` and the field."""
    bad = sorted(set(d) - _TOP_FIELDS - set(SIDES))
    if bad:
        raise SubjectFileError(f'{source}: unknown field subject.{bad[0]}')

    def num(v: Any, field: str, optional: bool = False) -> float | None:
        if v is None and optional:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SubjectFileError(f"{source}: field 'subject.{field}' must be a number, got {v!r}")
        return check_range(field, float(v), source)

    legs = {}
    for side in SIDES:
        block = d.get(side)
        if not isinstance(block, Mapping):
            raise SubjectFileError(f"{source}: field 'subject.{side}' missing or not a mapping")
        bad = sorted(set(block) - set(_LEG_FIELDS))
        if bad:
            raise SubjectFileError(f'{source}: unknown field subject.{side}.{bad[0]}')
        vals: dict[str, Any] = {}
        for f in _LEG_FIELDS:
            if f not in block:
                if f not in _LEG_OPTIONAL:
                    raise SubjectFileError(f"{source}: field 'subject.{side}.{f}' missing")
                continue
            vals[f] = num(block[f], f'{side}.{f}', optional=(f == 'asis_trochanter_m'))
        legs[side] = Leg(**vals)
    for f in ('body_mass_kg', 'height_m'):
        if f not in d:
            raise SubjectFileError(f"{source}: field 'subject.{f}' missing")
    return cls(name=str(d.get('name') or Path(source).stem),
               body_mass_kg=num(d['body_mass_kg'], 'body_mass_kg'),  # type: ignore[arg-type]
               height_m=num(d['height_m'], 'height_m'),              # type: ignore[arg-type]
               left=legs['left'], right=legs['right'],
               inter_asis_m=num(d.get('inter_asis_m'), 'inter_asis_m', optional=True),
               marker_diameter_m=num(d.get('marker_diameter_m'), 'marker_diameter_m', optional=True),
               source=str(d.get('source') or ''),
               static_trial=_path_field(d.get('static_trial'), 'static_trial', source))


def _path_field(value: Any, field: str, source: str) -> str | None:
    """A file path field (None when absent); relative paths are relative to the subject file."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise SubjectFileError(f"{source}: field 'subject.{field}' must be a file path, got {value!r}")
    p = Path(value)
    return str(p if p.is_absolute() or not Path(source).is_file() else Path(source).parent / p)


def load_subject(path: str | Path, cls: type[S] = Subject) -> S:  # type: ignore[assignment]
    """Read a subject YAML written by ``knee subject`` (one-line errors naming file and field)."""
    p = Path(path)
    doc = read_yaml(p, 'subject file', SubjectFileError)
    if not isinstance(doc, Mapping) or not isinstance(doc.get(SUBJECT_KEY), Mapping):
        raise SubjectFileError(f"{p}: field '{SUBJECT_KEY}' missing or not a mapping "
                               '(write the file with `knee subject STATIC.c3d --out FILE`)')
    return subject_from_mapping(doc[SUBJECT_KEY], str(p), cls)


def subject_knee_params(subject: Subject, side: str, params_path: str | Path | None = None,
                        check_assembly: bool = True) -> KneeParams:
    """The knee parameters of a run with ``--subject`` and ``--params``: the subject's
    personalised parameters (:meth:`Subject.knee_params` of the package defaults) *under* the
    fields that the ``model_node: ros__parameters:`` section of ``params_path`` sets, i.e. a field
    given explicitly in the parameter file wins, as given (not rescaled).  A file without that
    section contributes nothing.  With ``check_assembly`` the linkage is built once (a geometry
    that does not close fails here, naming the subject and the part)."""
    params = subject.knee_params(side)
    if params_path is not None:
        path = Path(params_path)
        data = read_yaml(path, 'knee parameters', KneeParamsError)
        if isinstance(data, Mapping) and (NODE_NAME in data or '/**' in data):
            params = params_from_mapping(_section(data, path), str(path), base=params)
    if check_assembly:
        from knee_model.linkage import KneeLinkage  # local import, as in params.load_knee_params
        try:
            KneeLinkage(params)
        except ValueError as exc:
            raise SubjectFileError(f'subject {subject.name!r} ({side}): knee linkage: {exc}') from None
    return params


def model_node_overrides(subject: Subject, side: str,
                         base: KneeParams | None = None) -> dict[str, float]:
    """The ``model_node`` ros__parameters that personalise the node to ``subject`` for ``side``:
    every :class:`~knee_model.params.KneeParams` field whose personalised value differs from
    ``base`` (default: the package's knee_model.yaml, the node's own defaults).

    The node started with ``base`` plus these overrides has exactly ``subject.knee_params(side,
    base)``.  For the precedence of :func:`subject_knee_params` (an explicit ``--params`` field
    wins), pass them before the user's parameter file (e.g. a ``model_node: ros__parameters:``
    file of these values given as the first ``--params-file``)."""
    b = base if base is not None else default_params()
    personal = subject.knee_params(side, b)
    return {f.name: float(getattr(personal, f.name)) for f in dataclasses.fields(KneeParams)
            if getattr(personal, f.name) != getattr(b, f.name)}

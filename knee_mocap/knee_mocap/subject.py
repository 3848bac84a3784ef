"""Subject measurements for the Plug-in Gait model: from the C3D PROCESSING group or YAML.

Field names carry their unit.  The C3D stores millimetres and degrees under Vicon's names
(``LLegLength``, ``LKneeWidth``, ``InterAsisDistance`` ...); YAML subject files use the field names
below (metres, radians).  :func:`load_subject` reads two layouts: the subject file that
``knee subject`` writes for every ``knee`` command (top-level ``subject:`` mapping,
knee_model.subject; its Plug-in Gait fields are taken, the knee model's segment lengths skipped),
and the Plug-in Gait layout of ``config/subject_example.yaml`` (top-level ``left``/``right``),
optionally in the ROS form ``subject: ros__parameters: {...}``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from knee_mocap.errors import SubjectError
from knee_mocap.recording import load_defaults

#: Plug-in Gait marker diameter (14 mm; Vicon Plug-in Gait reference guide), config/mocap.yaml.
DEFAULT_MARKER_DIAMETER_M: float = float(load_defaults()['plug_in_gait']['marker_diameter_m'])


@dataclass(frozen=True)
class SideMeasurements:
    """One leg's anthropometry as Plug-in Gait uses it."""

    leg_length_m: float
    knee_width_m: float
    ankle_width_m: float
    asis_trochanter_m: float | None = None  # None -> Davis regression from leg length
    tibial_torsion_rad: float = 0.0
    thigh_rotation_rad: float = 0.0


@dataclass(frozen=True)
class SubjectMeasurements:
    """Plug-in Gait subject measurements (SI units)."""

    left: SideMeasurements
    right: SideMeasurements
    inter_asis_m: float | None = None  # None -> measured from the ASIS markers
    marker_diameter_m: float = DEFAULT_MARKER_DIAMETER_M
    body_mass_kg: float | None = None
    height_m: float | None = None
    #: the static trial whose landmarks a cluster set rebuilds in the movement (CAST), absolute
    #: or relative to the subject file; None: none recorded
    static_trial: str | None = None

    def side(self, side: str) -> SideMeasurements:
        return self.left if side == 'left' else self.right

    def validate(self, source: str) -> SubjectMeasurements:
        """Range checks (a human leg, knee and ankle width); error names the field."""
        for name in ('left', 'right'):
            s = self.side(name)
            for f, lo, hi in (('leg_length_m', 0.3, 1.5), ('knee_width_m', 0.04, 0.25),
                              ('ankle_width_m', 0.03, 0.2)):
                v = getattr(s, f)
                if not (lo <= v <= hi):
                    raise SubjectError(f"{source}: field '{name}.{f}' = {v} m outside "
                                       f'[{lo}, {hi}] m')
        if not (0.005 <= self.marker_diameter_m <= 0.04):
            raise SubjectError(f"{source}: field 'marker_diameter_m' = {self.marker_diameter_m}"
                               ' m outside [0.005, 0.04] m')
        return self

    def to_yaml_dict(self) -> dict[str, Any]:
        return asdict(self)


_C3D_SIDE = {'leg_length_m': 'LegLength', 'knee_width_m': 'KneeWidth',
             'ankle_width_m': 'AnkleWidth', 'asis_trochanter_m': 'AsisTrocanterDistance',
             'tibial_torsion_rad': 'TibialTorsion', 'thigh_rotation_rad': 'ThighRotation'}


#: the per-leg values Plug-in Gait cannot do without (the others have defaults or regressions).
PIG_REQUIRED_FIELDS: tuple[str, ...] = ('leg_length_m', 'knee_width_m', 'ankle_width_m')


def missing_processing(values: dict[str, float]) -> list[tuple[str, str]]:
    """The required Plug-in Gait values absent (or <= 0, Vicon's "not measured") from C3D
    PROCESSING ``values``: ``[(Vicon name, field), ...]``, e.g. ``('LKneeWidth',
    'left.knee_width_m')``, in the order a person would measure them."""
    out = []
    for side, pre in (('left', 'L'), ('right', 'R')):
        for f in PIG_REQUIRED_FIELDS:
            key = pre + _C3D_SIDE[f]
            v = values.get(key)
            if v is None or not v > 0:
                out.append((key, f'{side}.{f}'))
    return out


def ask_positive(prompt: str, what: str) -> float:
    """Ask a person on the terminal (stderr, stdin) for a positive number until one is typed;
    end of input is a :class:`SubjectError` naming ``what``."""
    import sys

    while True:
        sys.stderr.write(prompt)
        sys.stderr.flush()
        line = sys.stdin.readline()
        if not line:
            raise SubjectError(f"subject value '{what}' not given (end of input)")
        try:
            v = float(line.strip())
        except ValueError:
            sys.stderr.write(f'  not a number: {line.strip()!r}\n')
            continue
        if v > 0:
            return v
        sys.stderr.write('  must be > 0\n')


def from_processing(values: dict[str, float], source: str = 'PROCESSING') -> SubjectMeasurements:
    """Convert C3D PROCESSING values (mm, degrees, Vicon names) to :class:`SubjectMeasurements`."""
    import math

    sides = {}
    for side, pre in (('left', 'L'), ('right', 'R')):
        kw: dict[str, Any] = {}
        for field_name, vicon in _C3D_SIDE.items():
            key = pre + vicon
            if key not in values:
                if field_name in PIG_REQUIRED_FIELDS:
                    raise SubjectError(f"{source}: field '{key}' missing (needed by Plug-in Gait;"
                                       ' give a subject file, --subject)')
                continue
            v = float(values[key])
            if field_name.endswith('_rad'):
                kw[field_name] = math.radians(v)
            elif field_name == 'asis_trochanter_m' and v <= 0:
                continue  # 0 means "not measured": regression
            else:
                kw[field_name] = v / 1000.0
        sides[side] = SideMeasurements(**kw)
    inter = values.get('InterAsisDistance')
    diam = values.get('MarkerDiameter')
    return SubjectMeasurements(
        left=sides['left'], right=sides['right'],
        inter_asis_m=float(inter) / 1000.0 if inter and inter > 0 else None,
        marker_diameter_m=float(diam) / 1000.0 if diam and diam > 0 else DEFAULT_MARKER_DIAMETER_M,
        body_mass_kg=float(values['Bodymass']) if values.get('Bodymass') else None,
        height_m=float(values['Height']) / 1000.0 if values.get('Height') else None,
    ).validate(source)


#: top-level key of the ``knee subject`` file (knee_model.subject, the one subject file of every
#: ``knee`` command).
SUBJECT_FILE_KEY = 'subject'
#: fields of the ``knee subject`` file that are the knee model's, not Plug-in Gait's: accepted
#: there and not used here (top level, per leg).  knee_bringup's tests check that these are
#: exactly knee_model.subject's fields beyond ours.
SUBJECT_FILE_MODEL_FIELDS: tuple[str, ...] = ('name', 'source')
SUBJECT_FILE_MODEL_LEG_FIELDS: tuple[str, ...] = ('thigh_length_m', 'shank_length_m')


def _is_subject_file(data: Any) -> bool:
    """``{'subject': {...}}`` as ``knee subject`` writes it (not the ROS ``ros__parameters`` form)."""
    return (isinstance(data, dict) and set(data) == {SUBJECT_FILE_KEY}
            and isinstance(data[SUBJECT_FILE_KEY], dict)
            and 'ros__parameters' not in data[SUBJECT_FILE_KEY])


def measurements_from_subject_file(doc: Any, source: str) -> SubjectMeasurements:
    """The Plug-in Gait measurements of a ``knee subject`` document (``{'subject': {...}}``): the
    PiG fields of its ``subject:`` mapping; the knee model's fields
    (:data:`SUBJECT_FILE_MODEL_FIELDS`, :data:`SUBJECT_FILE_MODEL_LEG_FIELDS`) are skipped, any
    other unknown field is an error naming it (prefixed ``subject.``)."""
    if not _is_subject_file(doc):
        raise SubjectError(f"{source}: field '{SUBJECT_FILE_KEY}' missing or not a mapping")
    inner = doc[SUBJECT_FILE_KEY]
    data: dict[str, Any] = {k: v for k, v in inner.items() if k not in SUBJECT_FILE_MODEL_FIELDS}
    for side in ('left', 'right'):
        if isinstance(data.get(side), dict):
            data[side] = {k: v for k, v in data[side].items()
                          if k not in SUBJECT_FILE_MODEL_LEG_FIELDS}
    return measurements_from_mapping(data, source, prefix=f'{SUBJECT_FILE_KEY}.')


def load_subject(path: str | Path) -> SubjectMeasurements:
    """Read a YAML subject file in either layout: the ``knee subject`` file (top-level
    ``subject:`` mapping, :func:`measurements_from_subject_file`) or the Plug-in Gait layout of
    ``config/subject_example.yaml`` (top-level ``left``/``right``, also in the ROS form
    ``node: ros__parameters: {...}``)."""
    path = Path(path)
    try:
        with open(path, encoding='utf-8') as fh:
            text = fh.read()
    except OSError as exc:
        raise type(exc)(f'{path}: cannot read subject file ({exc.strerror or exc})') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SubjectError(f'{path}: not valid YAML ({type(exc).__name__})') from None
    if _is_subject_file(data):
        return measurements_from_subject_file(data, str(path))
    if isinstance(data, dict) and len(data) == 1:
        inner = next(iter(data.values()))
        if isinstance(inner, dict) and 'ros__parameters' in inner:
            data = inner['ros__parameters']
    return measurements_from_mapping(data, str(path))


def measurements_from_mapping(data: Any, source: str, prefix: str = '') -> SubjectMeasurements:
    """:class:`SubjectMeasurements` from the Plug-in Gait layout (``left``/``right`` blocks of
    :class:`SideMeasurements` fields, top-level :class:`SubjectMeasurements` fields); a ``null``
    optional value takes its default.  Errors name ``source`` and the field (after ``prefix``)."""
    if not isinstance(data, dict):
        raise SubjectError(f'{source}: expected a mapping of subject fields')
    side_names = {f.name for f in fields(SideMeasurements)}
    top_names = {f.name for f in fields(SubjectMeasurements)} - {'left', 'right'}
    unknown = set(data) - top_names - {'left', 'right'}
    if unknown:
        raise SubjectError(f"{source}: unknown field '{prefix}{sorted(unknown)[0]}'")

    def number(v: Any, name: str) -> float:
        if isinstance(v, bool):
            raise SubjectError(f"{source}: field '{prefix}{name}' must be a number, got {v!r}")
        try:
            return float(v)
        except (TypeError, ValueError):
            raise SubjectError(f"{source}: field '{prefix}{name}' must be a number, "
                               f'got {v!r}') from None

    sides = {}
    for side in ('left', 'right'):
        block = data.get(side)
        if not isinstance(block, dict):
            raise SubjectError(f"{source}: field '{prefix}{side}' missing or not a mapping")
        bad = set(block) - side_names
        if bad:
            raise SubjectError(f"{source}: unknown field '{prefix}{side}.{sorted(bad)[0]}'")
        try:
            sides[side] = SideMeasurements(**{k: number(v, f'{side}.{k}') for k, v in block.items()
                                              if v is not None})
        except TypeError as exc:
            raise SubjectError(f"{source}: field '{prefix}{side}': {exc}") from None
    top: dict[str, Any] = {k: number(data[k], k) for k in top_names - {'static_trial'}
                           if data.get(k) is not None}
    static = data.get('static_trial')
    if static is not None:
        if not isinstance(static, str) or not static.strip():
            raise SubjectError(f"{source}: field '{prefix}static_trial' must be a file path,"
                               f' got {static!r}')
        # relative to the subject file
        base = Path(source).parent if Path(source).is_file() else Path('.')
        top['static_trial'] = str(base / static) if not Path(static).is_absolute() else static
    return SubjectMeasurements(left=sides['left'], right=sides['right'], **top).validate(source)

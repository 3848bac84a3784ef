"""Knee model parameters: one frozen, typed, unit-named dataclass loaded from YAML.

The single source of the default values is ``knee_model/config/knee_model.yaml`` (ROS form
``model_node: ros__parameters:``, so the same file is the node's ``--params-file``).  Every field
has a :class:`ParamSpec` (description and admissible range) in :data:`PARAMETER_SPECS`; the loader
enforces the ranges and the node turns them into ``ParameterDescriptor`` s.

Frames (docs/contract.md): sagittal plane, x anterior, y proximal, origin at the centre
of the femoral condyle circle.  Tibia-frame points are given in the tibia frame, which coincides
with the femur frame at 0 deg flexion.  Knee flexion ``q`` is positive; the tibia then turns by
``-q`` about +z.

Sources of the defaults (docs/anchors.md, and the 2016 thesis it summarises under "The original
study"); the full discussion is in docs/model.md:

* ``condyle_radius_m`` = 30 mm, ``patella_radius_m`` = 23 mm, ``tibia_length_m`` = 0.40 m,
  ``tibia_mass_kg`` = 3.75 kg, ``patella_mass_kg`` = 0.31 kg, ``femur_length_m`` = 0.46 m: thesis
  sections 5.3 and 6.2.
* Cruciate four-bar: attachment points designed (docs/model.md, "Geometry") so that ACL = 28.8 mm
  (31 +- 3 mm, Odensten & Gillquist 1985), PCL = 36.3 mm (33.2 +- 3.1 mm),
  ACL : tibial link : PCL : femoral link = 7.1 : 7.0 : 8.9 : 5.1 (Mueller 7.1 : 7.9 : 10.0 : 6.1),
  the cruciates crossing over the whole range, and the femoral condyle circle within 1.7 mm of
  the tibial plateau line (least-squares fit, 8.4 deg posterior slope) from -10 to 120 deg.
* ``patellar_ligament_length_m`` = 50 mm (45-55 mm; Sancisi 2011: 48.67 mm); the trochlear circle
  (patella guide pivot, centre 10 mm proximal of the condyle centre, radius 25 mm) and the
  tuberosity were chosen so that the quadriceps moment arm is ~47 mm near extension, 39 mm at 50 deg
  and ~20 mm in deep flexion (ANCHORS.md: ~50 -> ~20 mm; 31-47 mm between 50 and 10 deg).
* Segment inertia ratios: Winter 2009 Table 4.1 (``tibia_com_ratio`` 0.433,
  ``tibia_gyration_ratio`` 0.302, foot 0.0145 of body mass, gyration 0.475 of foot length).
* Reference subject for :meth:`KneeParams.personalised`: height 1.626 m and mass 80.6 kg, the
  values at which Winter's shank length (0.246 H) and mass (0.0465 M) equal the thesis tibia.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

#: node whose ``ros__parameters`` section holds the knee parameters.
NODE_NAME = 'model_node'
#: the package's share/config file name.
CONFIG_NAME = 'knee_model.yaml'
PACKAGE = 'knee_model'


def default_config_yaml(name: str) -> Path:
    """A file of the package's ``config/`` directory: the source tree's (editable install), else
    the ament share directory (colcon install, with or without ``--symlink-install``:
    ``<prefix>/share/knee_model/config/<name>``, installed by setup.py's ``data_files`` and found
    through ``AMENT_PREFIX_PATH`` or as the prefix this module is installed under).  If it is
    found nowhere, the source-tree path is returned, so that the loader's error names it."""
    here = Path(__file__).resolve()
    src = here.parents[1] / 'config' / name
    if src.is_file():
        return src
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            shared = Path(get_package_share_directory(PACKAGE)) / 'config' / name
            if shared.is_file():
                return shared
        except (PackageNotFoundError, OSError):
            pass
    except ImportError:
        pass
    for parent in here.parents:                 # <prefix>/lib/pythonX.Y/site-packages/knee_model
        cand = parent / 'share' / PACKAGE / 'config' / name
        if cand.is_file():
            return cand
    return src


def default_knee_yaml() -> Path:
    """The package's knee parameter file (:data:`CONFIG_NAME`, see :func:`default_config_yaml`)."""
    return default_config_yaml(CONFIG_NAME)


#: the default file as found at import (see :func:`default_knee_yaml`).
DEFAULT_KNEE_YAML = default_knee_yaml()

# Winter 2009, Table 4.1 (ANCHORS.md "Anthropometry"): fractions of body height / body mass.
WINTER_SHANK_LENGTH_PER_HEIGHT = 0.246
WINTER_SHANK_MASS_PER_BODY_MASS = 0.0465
WINTER_SHANK_COM_FROM_PROXIMAL = 0.433
WINTER_SHANK_GYRATION_PER_LENGTH = 0.302
WINTER_THIGH_LENGTH_PER_HEIGHT = 0.245
WINTER_FOOT_LENGTH_PER_HEIGHT = 0.152
WINTER_ANKLE_HEIGHT_PER_HEIGHT = 0.039
WINTER_FOOT_MASS_PER_BODY_MASS = 0.0145
WINTER_FOOT_GYRATION_PER_LENGTH = 0.475


class KneeParamsError(ValueError):
    """Bad knee parameter or file: the message names the file and/or the field."""


@dataclass(frozen=True)
class ParamSpec:
    """Description and admissible range of one parameter."""

    description: str
    min_value: float
    max_value: float


@dataclass(frozen=True)
class KneeParams:
    """All knee-model parameters (SI, unit-named).  See the module docstring for sources."""

    # --- reference subject (what the geometry below belongs to)
    body_height_m: float
    body_mass_kg: float
    # --- femur and condyle
    femur_length_m: float
    condyle_radius_m: float
    # --- cruciate four-bar (femur points: femur frame; tibia points: tibia frame)
    acl_femur_x_m: float
    acl_femur_y_m: float
    acl_tibia_x_m: float
    acl_tibia_y_m: float
    pcl_femur_x_m: float
    pcl_femur_y_m: float
    pcl_tibia_x_m: float
    pcl_tibia_y_m: float
    # --- tibial plateau line (tibia frame): y = plateau_y_m + tan(-slope) * x ... see tibia_plateau
    plateau_y_m: float
    plateau_posterior_slope_rad: float
    # --- patella and extensor mechanism
    tuberosity_x_m: float
    tuberosity_y_m: float
    patellar_ligament_length_m: float
    patella_radius_m: float
    patella_ligament_angle_rad: float
    trochlea_centre_x_m: float
    trochlea_centre_y_m: float
    trochlea_radius_m: float
    quadriceps_origin_x_m: float
    quadriceps_origin_y_m: float
    # --- hamstrings (flexor)
    hamstring_origin_x_m: float
    hamstring_origin_y_m: float
    hamstring_insertion_x_m: float
    hamstring_insertion_y_m: float
    # --- segment inertia
    tibia_length_m: float
    tibia_mass_kg: float
    tibia_com_ratio: float
    tibia_gyration_ratio: float
    foot_mass_kg: float
    foot_com_anterior_m: float
    foot_com_below_ankle_m: float
    foot_gyration_m: float
    patella_mass_kg: float
    # --- passive end-range moment and joint damping
    passive_extension_limit_rad: float
    passive_flexion_limit_rad: float
    passive_limit_moment_nm: float
    passive_limit_width_rad: float
    passive_damping_nm_s_rad: float
    # --- muscle actuators (length set-point tracked by a force-limited servo)
    quadriceps_stiffness_n_m: float
    quadriceps_damping_n_s_m: float
    quadriceps_max_force_n: float
    #: the patient's quadriceps strength: the fraction of quadriceps_max_force_n it can give (1)
    quadriceps_strength: float
    hamstring_max_force_n: float
    force_smoothing_n: float
    quadriceps_max_speed_m_s: float

    # ------------------------------------------------------------------------------------------
    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise KneeParamsError(f"field '{f.name}': expected a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise KneeParamsError(f"field '{f.name}': not finite ({value!r})")
            spec = PARAMETER_SPECS[f.name]
            if not spec.min_value <= float(value) <= spec.max_value:
                raise KneeParamsError(
                    f"field '{f.name}' = {value!r} outside [{spec.min_value}, {spec.max_value}]")
            object.__setattr__(self, f.name, float(value))
        if self.passive_extension_limit_rad >= self.passive_flexion_limit_rad:
            raise KneeParamsError("field 'passive_extension_limit_rad' must be below "
                                  "'passive_flexion_limit_rad'")

    # ------------------------------------------------------------------------------------------
    @property
    def hip_position_m(self) -> tuple[float, float]:
        """Femur-frame hip centre, about which the femur turns with the thigh angle."""
        return (0.0, self.femur_length_m)

    @property
    def guide_length_m(self) -> float:
        """Patella guide link (trochlea centre to patella centre): trochlea radius + r, the disk
        touching the trochlear circle."""
        return self.trochlea_radius_m + self.patella_radius_m

    @property
    def length_scale(self) -> float:
        """Ratio of this subject's shank length to the default (thesis) tibia."""
        return self.tibia_length_m / DEFAULT_TIBIA_LENGTH_M

    def replace(self, **changes: float) -> 'KneeParams':
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def personalised(self, height_m: float, mass_kg: float) -> 'KneeParams':
        """Scale this parameter set to a subject of ``height_m`` and ``mass_kg`` (Winter 2009).

        Lengths (knee geometry included) scale with the shank length 0.246 H, masses with body
        mass (shank 0.0465 M, foot 0.0145 M, patella in proportion to the shank), inertias follow
        from the scaled masses and gyration radii (so they scale with M L^2), muscle forces and
        stiffnesses with M (force per body weight kept), the passive moments with M L.
        """
        if not (0.5 <= height_m <= 2.5):
            raise KneeParamsError(f"height_m = {height_m!r} outside [0.5, 2.5] m")
        if not (10.0 <= mass_kg <= 300.0):
            raise KneeParamsError(f"mass_kg = {mass_kg!r} outside [10, 300] kg")
        k_len = WINTER_SHANK_LENGTH_PER_HEIGHT * height_m / self.tibia_length_m
        k_mass = mass_kg / self.body_mass_kg
        length_fields = [f.name for f in dataclasses.fields(self)
                         if f.name.endswith('_m') and f.name not in ('body_height_m',)]
        changes: dict[str, float] = {name: getattr(self, name) * k_len for name in length_fields}
        foot_len = WINTER_FOOT_LENGTH_PER_HEIGHT * height_m
        changes.update(
            body_height_m=height_m,
            body_mass_kg=mass_kg,
            tibia_length_m=WINTER_SHANK_LENGTH_PER_HEIGHT * height_m,
            femur_length_m=self.femur_length_m * k_len,
            tibia_mass_kg=WINTER_SHANK_MASS_PER_BODY_MASS * mass_kg,
            foot_mass_kg=WINTER_FOOT_MASS_PER_BODY_MASS * mass_kg,
            foot_gyration_m=WINTER_FOOT_GYRATION_PER_LENGTH * foot_len,
            patella_mass_kg=self.patella_mass_kg * k_mass,
            passive_limit_moment_nm=self.passive_limit_moment_nm * k_mass * k_len,
            passive_damping_nm_s_rad=self.passive_damping_nm_s_rad * k_mass * k_len ** 2,
            quadriceps_stiffness_n_m=self.quadriceps_stiffness_n_m * k_mass / k_len,
            quadriceps_damping_n_s_m=self.quadriceps_damping_n_s_m * k_mass / k_len,
            quadriceps_max_force_n=self.quadriceps_max_force_n * k_mass,
            hamstring_max_force_n=self.hamstring_max_force_n * k_mass,
            force_smoothing_n=self.force_smoothing_n * k_mass,
        )
        return dataclasses.replace(self, **changes)


DEFAULT_TIBIA_LENGTH_M = 0.40
"""Thesis section 6.2: tibia length (the reference of :attr:`KneeParams.length_scale`)."""

_L = (-0.5, 0.5)   # admissible range of a point coordinate, m
PARAMETER_SPECS: dict[str, ParamSpec] = {
    'body_height_m': ParamSpec('body height of the subject the parameters describe, m', 0.5, 2.5),
    'body_mass_kg': ParamSpec('body mass of the subject, kg', 10.0, 300.0),
    'femur_length_m': ParamSpec('condyle centre to hip centre (femur turns about the hip), m', 0.1, 1.0),
    'condyle_radius_m': ParamSpec('femoral condyle circle radius R (thesis: 30 mm), m', 0.005, 0.1),
    'acl_femur_x_m': ParamSpec('ACL femoral attachment, x (femur frame), m', *_L),
    'acl_femur_y_m': ParamSpec('ACL femoral attachment, y (femur frame), m', *_L),
    'acl_tibia_x_m': ParamSpec('ACL tibial attachment, x (tibia frame), m', *_L),
    'acl_tibia_y_m': ParamSpec('ACL tibial attachment, y (tibia frame), m', *_L),
    'pcl_femur_x_m': ParamSpec('PCL femoral attachment, x (femur frame), m', *_L),
    'pcl_femur_y_m': ParamSpec('PCL femoral attachment, y (femur frame), m', *_L),
    'pcl_tibia_x_m': ParamSpec('PCL tibial attachment, x (tibia frame), m', *_L),
    'pcl_tibia_y_m': ParamSpec('PCL tibial attachment, y (tibia frame), m', *_L),
    'plateau_y_m': ParamSpec('tibial plateau line height at x = 0 (tibia frame), m', *_L),
    'plateau_posterior_slope_rad': ParamSpec('posterior slope of the plateau line, rad', -0.5, 0.5),
    'tuberosity_x_m': ParamSpec('tibial tuberosity (patellar ligament insertion), x (tibia frame), m', *_L),
    'tuberosity_y_m': ParamSpec('tibial tuberosity, y (tibia frame), m', *_L),
    'patellar_ligament_length_m': ParamSpec('tuberosity to patella distal pole (45-55 mm), m', 0.01, 0.2),
    'patella_radius_m': ParamSpec('patella disk radius r (thesis: 23 mm), m', 0.005, 0.1),
    'patella_ligament_angle_rad': ParamSpec(
        'angle from the patellar ligament to the patella long axis (+ = patella tilted posteriorly), rad',
        -1.5, 1.5),
    'trochlea_centre_x_m': ParamSpec('centre of the trochlear circle the patella rides on, x (femur frame), m', *_L),
    'trochlea_centre_y_m': ParamSpec('centre of the trochlear circle, y (femur frame), m', *_L),
    'trochlea_radius_m': ParamSpec('trochlear circle radius (patella guide = this + patella radius), m', 0.005, 0.1),
    'quadriceps_origin_x_m': ParamSpec('effective quadriceps origin on the femur, x, m', *_L),
    'quadriceps_origin_y_m': ParamSpec('effective quadriceps origin on the femur, y, m', 0.05, 1.0),
    'hamstring_origin_x_m': ParamSpec('effective hamstring origin (femur frame), x, m', *_L),
    'hamstring_origin_y_m': ParamSpec('effective hamstring origin (femur frame), y, m', 0.05, 1.0),
    'hamstring_insertion_x_m': ParamSpec('hamstring insertion on the tibia, x (tibia frame), m', *_L),
    'hamstring_insertion_y_m': ParamSpec('hamstring insertion on the tibia, y (tibia frame), m', *_L),
    'tibia_length_m': ParamSpec('tibia (knee to ankle) length (thesis: 0.40 m), m', 0.1, 1.0),
    'tibia_mass_kg': ParamSpec('shank (tibia) mass (thesis: 3.75 kg), kg', 0.1, 30.0),
    'tibia_com_ratio': ParamSpec('shank COM from the knee / tibia length (Winter 0.433)', 0.1, 0.9),
    'tibia_gyration_ratio': ParamSpec('shank radius of gyration about its COM / length (Winter 0.302)',
                                      0.01, 0.9),
    'foot_mass_kg': ParamSpec('foot mass, rigidly attached to the shank at the ankle, kg', 0.0, 10.0),
    'foot_com_anterior_m': ParamSpec('foot COM anterior of the ankle (tibia frame), m', -0.3, 0.3),
    'foot_com_below_ankle_m': ParamSpec('foot COM below the ankle along the tibia axis, m', -0.3, 0.3),
    'foot_gyration_m': ParamSpec('foot radius of gyration about its COM, m', 0.0, 0.5),
    'patella_mass_kg': ParamSpec('patella + ligament mass (thesis: 0.31 kg), kg', 0.0, 3.0),
    'passive_extension_limit_rad': ParamSpec('flexion below which the passive extension stop acts, rad',
                                             -0.8, 0.5),
    'passive_flexion_limit_rad': ParamSpec('flexion above which the passive flexion stop acts, rad',
                                           0.5, 3.0),
    'passive_limit_moment_nm': ParamSpec('passive end-range moment at the limit angle, N*m', 0.0, 200.0),
    'passive_limit_width_rad': ParamSpec('e-folding angle of the passive end-range moment, rad', 0.005, 1.0),
    'passive_damping_nm_s_rad': ParamSpec('viscous knee joint damping, N*m*s/rad', 0.0, 50.0),
    'quadriceps_stiffness_n_m': ParamSpec('quadriceps servo stiffness on the length error, N/m', 0.0, 1e8),
    'quadriceps_damping_n_s_m': ParamSpec('quadriceps servo damping on the length rate, N*s/m', 0.0, 1e7),
    'quadriceps_max_force_n': ParamSpec('quadriceps maximum tension, N', 1.0, 1e5),
    'quadriceps_strength': ParamSpec("patient's quadriceps strength: fraction of quadriceps_max_force_n "
                                     'the muscle can give (1 healthy), 1', 0.0, 1.0),
    'hamstring_max_force_n': ParamSpec('hamstring maximum tension, N', 0.0, 1e5),
    'force_smoothing_n': ParamSpec('softplus width of the pull-only muscle forces, N', 1e-3, 1e3),
    'quadriceps_max_speed_m_s': ParamSpec('rate limit of the quadriceps length set-point (du_max), m/s',
                                          0.001, 10.0),
}

FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(KneeParams))
assert set(FIELD_NAMES) == set(PARAMETER_SPECS), 'PARAMETER_SPECS out of sync with KneeParams'


# -- parameter names in ROS parameter files ---------------------------------------------------
#: the section of a ROS parameter file that applies to every node.
WILDCARD_SECTION = '/**'
#: parameters rclpy declares on every node itself: valid in any node's section.
ROS_NODE_PARAMETERS: tuple[str, ...] = ('use_sim_time', 'start_type_description_service')
#: prefix of rclpy's per-topic QoS override parameters (valid in any node's section).
ROS_QOS_OVERRIDE_PREFIX = 'qos_overrides.'


def nearest_name(name: str, known: Iterable[str]) -> str | None:
    """The known name closest to a misspelt ``name`` (``difflib``), or None when none is close."""
    found = difflib.get_close_matches(str(name), sorted(known), n=1, cutoff=0.6)
    return found[0] if found else None


def unknown_name_message(source: str, what: str, name: object, known: Iterable[str]) -> str:
    """One line: ``source: unknown <what> 'name' (did you mean 'nearest'?)``."""
    near = nearest_name(str(name), known)
    return f'{source}: unknown {what} {name!r}' + (f' (did you mean {near!r}?)' if near else '')


def is_ros_node_parameter(name: str) -> bool:
    """Whether ``name`` is one of the parameters every rclpy node has."""
    return name in ROS_NODE_PARAMETERS or name.startswith(ROS_QOS_OVERRIDE_PREFIX)


def check_parameter_names(names: Iterable[object], known: Iterable[str], source: str,
                          error: type[ValueError] = ValueError) -> None:
    """Raise ``error`` naming ``source``, the first unknown name of ``names`` and the nearest
    known one; ``known`` plus the ROS node parameters (:func:`is_ros_node_parameter`) are valid."""
    valid = set(known) | set(ROS_NODE_PARAMETERS)
    for name in sorted(names, key=str):
        if name not in valid and not (isinstance(name, str) and is_ros_node_parameter(name)):
            raise error(unknown_name_message(source, 'parameter', name, valid))


@functools.lru_cache(maxsize=1)
def model_node_parameter_names() -> frozenset[str]:
    """Every parameter the model node declares: the knee fields, the orthosis fields and the
    node's own (:data:`knee_model.model_node.NODE_PARAMETERS`, ``realtime_priority``)."""
    from knee_model.model_node import NODE_PARAMETERS
    from knee_model.orthosis import ORTHOSIS_PARAMETER_SPECS
    from knee_model.spin import PRIORITY_PARAM
    return (frozenset(PARAMETER_SPECS) | frozenset(ORTHOSIS_PARAMETER_SPECS)
            | frozenset(NODE_PARAMETERS) | {PRIORITY_PARAM})


def check_model_node_names(data: Any, path: Path) -> None:
    """A parameter file's ``model_node`` section may set only model node parameters: an unknown
    name (``screw_leed_m``) is an error naming the file, the name and the nearest valid one."""
    node = data.get(NODE_NAME) if isinstance(data, Mapping) else None
    params = node.get('ros__parameters') if isinstance(node, Mapping) else None
    if isinstance(params, Mapping):
        check_parameter_names(params, model_node_parameter_names(), f'{path}: {NODE_NAME}',
                              KneeParamsError)


def _section(data: Any, path: Path) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise KneeParamsError(f'{path}: expected a YAML mapping at the top level')
    node = data.get(NODE_NAME, data.get(WILDCARD_SECTION))
    if not isinstance(node, Mapping) or not isinstance(node.get('ros__parameters'), Mapping):
        raise KneeParamsError(f"{path}: missing '{NODE_NAME}: ros__parameters:' section")
    check_model_node_names(data, path)
    return node['ros__parameters']


def params_from_mapping(values: Mapping[str, Any], source: str = '<mapping>',
                        base: KneeParams | None = None) -> KneeParams:
    """Build :class:`KneeParams` from a flat mapping; keys that are not knee fields (node or
    orthosis parameters sharing the section) are ignored; missing fields come from ``base``."""
    merged: dict[str, Any] = dataclasses.asdict(base) if base is not None else {}
    merged.update({k: v for k, v in values.items() if k in PARAMETER_SPECS})
    missing = [name for name in FIELD_NAMES if name not in merged]
    if missing:
        raise KneeParamsError(f"{source}: missing field '{missing[0]}'")
    try:
        return KneeParams(**{name: merged[name] for name in FIELD_NAMES})
    except KneeParamsError as exc:
        raise KneeParamsError(f'{source}: {exc}') from None


def load_knee_params(path: str | Path | None = None, check_assembly: bool = True) -> KneeParams:
    """Load parameters from a ``model_node: ros__parameters:`` YAML file.

    ``path=None`` reads the package default.  A file may give only some fields: the others come
    from the default file.  With ``check_assembly`` the linkage is built once, so a geometry that
    does not close over -10..120 deg fails here with a message naming the angle and the part.
    """
    default = _read(DEFAULT_KNEE_YAML, None)
    params = default if path is None else _read(Path(path), default)
    if check_assembly:
        from knee_model.linkage import KneeLinkage  # local import: linkage imports this module
        try:
            KneeLinkage(params)
        except ValueError as exc:
            raise KneeParamsError(f'{path or DEFAULT_KNEE_YAML}: {exc}') from None
    return params


def read_yaml(path: Path, what: str, error: type[ValueError]) -> Any:
    """Parsed YAML document of ``path``; an unreadable file raises OSError (same subclass) and
    bad YAML ``error``, both one line naming the file (``what``: e.g. 'knee parameters')."""
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        raise type(exc)(f'{path}: cannot read {what} ({exc.strerror or exc})') from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f'{path}: not valid YAML ({str(exc).splitlines()[0]})') from None


def _read(path: Path, base: KneeParams | None) -> KneeParams:
    data = read_yaml(path, 'knee parameters', KneeParamsError)
    return params_from_mapping(_section(data, path), str(path), base)


def default_params() -> KneeParams:
    """The package default parameters (knee_model/config/knee_model.yaml)."""
    return load_knee_params(None, check_assembly=False)

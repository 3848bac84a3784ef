"""Knee flexion and thigh inclination from a marker recording (three-point or Plug-in Gait).

* ``three_point`` - the thesis's method (sections 4.4 and the appendix code): hip, knee and
  ankle points projected into the sagittal plane, the knee's interior angle by the law of
  cosines, flexion = 180 deg - interior angle, signed negative when the knee point lies
  behind the hip-ankle line (hyperextension; a flexed knee lies in front of it).  The hip point
  is a trochanter marker (``LHIP``/``RHIP`` or an alias), else a single ``HIP`` marker as in the
  thesis's appendix code, else the Plug-in Gait (Davis) hip joint centre; knee and ankle points
  are the ``KNE`` and ``ANK`` markers.
* ``pig`` - the conventional gait model (:mod:`knee_mocap.pig`), flexion as Plug-in Gait.

Markers are low-pass filtered first (zero-phase Butterworth, :mod:`knee_mocap.filters`).  The
sagittal plane is spanned by the lab vertical and the pelvis's anterior axis projected onto the
floor (or the walking direction when there are no pelvis markers).  Thigh inclination is the angle
of the thigh long axis (hip point -> knee centre) from the downward vertical in that plane,
positive when the knee is in front of the hip (hip flexion), as the contract defines it.

Core module: SI units (rad, rad/s, rad/s^2), no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from knee_mocap import pig
from knee_mocap.errors import MarkerError, SubjectError
from knee_mocap.events import SIDES
from knee_mocap.filters import DEFAULT_CUTOFF_HZ, DEFAULT_ORDER, derivative, lowpass
from knee_mocap.recording import LabelDict, Recording
from knee_mocap.subject import SubjectMeasurements, from_processing

METHODS = ('pig', 'three_point')
PREFIX = pig.SIDE_PREFIX
#: names of a trochanter ("hip") marker per side for the three-point method (aliases also apply).
HIP_MARKERS = ('HIP', 'GTR', 'TROC')


@dataclass
class KneeAngles:
    """Knee flexion and thigh inclination per side, SI units, on the recording's time base."""

    time_s: np.ndarray
    rate_hz: float
    sides: tuple[str, ...]
    method: str
    flexion_rad: dict[str, np.ndarray] = field(default_factory=dict)
    flexion_rate_rad_s: dict[str, np.ndarray] = field(default_factory=dict)
    thigh_inclination_rad: dict[str, np.ndarray] = field(default_factory=dict)
    thigh_rate_rad_s: dict[str, np.ndarray] = field(default_factory=dict)
    thigh_acc_rad_s2: dict[str, np.ndarray] = field(default_factory=dict)
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    valid_side: dict[str, np.ndarray] = field(default_factory=dict)
    hip_point: dict[str, str] = field(default_factory=dict)  # what served as the hip, per side
    #: hip point in the contract's lab sagittal plane: (n, 2) columns x (along
    #: :attr:`progression`), y (up), m; and its rate, m/s
    hip_sagittal_m: dict[str, np.ndarray] = field(default_factory=dict)
    hip_sagittal_m_s: dict[str, np.ndarray] = field(default_factory=dict)
    #: the contract's lab axes in the file's frame: rows x (direction of walking, horizontal),
    #: y (up), z (right) -- ``lab_vector = progression @ file_vector``
    progression: np.ndarray = field(default_factory=lambda: np.eye(3))


def _vertical(rec: Recording) -> np.ndarray:
    up = np.zeros(3)
    up[rec.up_axis] = 1.0
    return up


def sagittal_forward(markers: LabelDict, up: np.ndarray, n: int) -> np.ndarray:
    """Per-frame unit anterior direction on the floor (pelvis x axis, else walking direction)."""
    if all(m in markers for m in ('LASI', 'RASI')) and (
            'SACR' in markers or all(m in markers for m in ('LPSI', 'RPSI'))):
        sacrum = (markers['SACR'] if 'SACR' in markers
                  else 0.5 * (markers['LPSI'] + markers['RPSI']))
        fwd = 0.5 * (markers['LASI'] + markers['RASI']) - sacrum
    else:
        pts = np.stack([np.asarray(markers[k]) for k in markers], axis=0)
        centre = np.nanmean(pts, axis=0)
        ok = np.flatnonzero(np.all(np.isfinite(centre), axis=1))
        fwd = np.zeros((n, 3))
        if ok.size >= 2:
            fwd[:] = centre[ok[-1]] - centre[ok[0]]
    fwd = fwd - np.outer(fwd @ up, up)
    norm = np.linalg.norm(fwd, axis=1)
    if not np.any(norm > 1e-6):
        # no progression and no pelvis: the first horizontal lab axis
        axis = 0 if up[0] == 0 else 1
        fwd = np.zeros((n, 3))
        fwd[:, axis] = 1.0
        return fwd
    with np.errstate(invalid='ignore', divide='ignore'):
        return fwd / norm[:, None]


def lab_axes(fwd: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The contract's lab axes (rows x forward, y up, z right) from per-frame forward directions.

    The direction of walking is the mean of the frames' horizontal forward directions, fixed
    for the recording (a turn within one file is not followed).
    """
    mean = np.nanmean(fwd, axis=0) if np.any(np.isfinite(fwd)) else np.zeros(3)
    mean = mean - (mean @ up) * up
    norm = float(np.linalg.norm(mean))
    if not np.isfinite(norm) or norm < 1e-9:
        mean = np.zeros(3)
        mean[0 if up[0] == 0 else 1] = 1.0
        norm = 1.0
    x = mean / norm
    return np.stack([x, up, np.cross(x, up)])


def inclination(upper: np.ndarray, lower: np.ndarray, fwd: np.ndarray, up: np.ndarray
                ) -> np.ndarray:
    """Angle of the segment upper->lower from the downward vertical, + when lower is in front."""
    v = lower - upper
    return np.arctan2(np.sum(v * fwd, axis=1), -(v @ up))


def three_point_flexion(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, fwd: np.ndarray,
                        up: np.ndarray) -> np.ndarray:
    """Thesis three-point flexion (rad) in the sagittal plane by the law of cosines.

    a = |hip-knee|, b = |ankle-knee|, c = |hip-ankle| (sagittal projections);
    interior = acos((a^2 + b^2 - c^2) / (2ab)); flexion = pi - interior, negative when the knee
    point is behind the hip-ankle line (hyperextension); a flexed knee lies in front of it.
    """
    def proj(p: np.ndarray) -> np.ndarray:
        return np.stack([np.sum(p * fwd, axis=1), p @ up], axis=1)

    h, k, a_ = proj(hip), proj(knee), proj(ankle)
    a = np.linalg.norm(h - k, axis=1)
    b = np.linalg.norm(a_ - k, axis=1)
    c = np.linalg.norm(h - a_, axis=1)
    with np.errstate(invalid='ignore', divide='ignore'):
        interior = np.arccos(np.clip((a ** 2 + b ** 2 - c ** 2) / (2 * a * b), -1.0, 1.0))
    # sign: 2-D cross of (ankle-hip) x (knee-hip) in (forward, up) coordinates, > 0 when the
    # knee lies anterior of the hip-ankle line (flexion) for a leg pointing down
    d = a_ - h
    e = k - h
    cross = d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]
    sign = np.where(cross * np.sign(-d[:, 1]) >= 0, 1.0, -1.0)
    return sign * (np.pi - interior)


def resolve_subject(rec: Recording, subject: SubjectMeasurements | None) -> SubjectMeasurements:
    """The given subject, else the C3D PROCESSING measurements; error names what is missing."""
    if subject is not None:
        return subject
    if not rec.subject:
        raise SubjectError(f'{rec.path}: no PROCESSING subject measurements in the file;'
                           ' give a YAML subject file (--subject)')
    return from_processing(rec.subject, source=f'{rec.path} PROCESSING')


def _filtered(rec: Recording, names: set[str], cutoff_hz: float | None, order: int) -> LabelDict:
    out = LabelDict(path=rec.path)
    for name in names:
        arr = rec.markers[name]
        out[name] = lowpass(arr, rec.rate_hz, cutoff_hz, order) if cutoff_hz else arr
    return out


def available_sides(rec: Recording, method: str) -> tuple[str, ...]:
    """Sides whose knee and ankle markers (and, for pig, thigh and tibia wands) are present."""
    sides = []
    for side in SIDES:
        p = PREFIX[side]
        need = [p + 'KNE', p + 'ANK'] + ([p + 'THI', p + 'TIB'] if method == 'pig' else [])
        if all(n in rec.markers for n in need):
            sides.append(side)
    return tuple(sides)


def compute_knee_angles(rec: Recording, method: str = 'pig',
                        subject: SubjectMeasurements | None = None,
                        cutoff_hz: float | None = DEFAULT_CUTOFF_HZ, order: int = DEFAULT_ORDER,
                        sides: tuple[str, ...] | None = None) -> KneeAngles:
    """Knee flexion, its rate, and thigh inclination (+ rate, acceleration) for each side.

    ``cutoff_hz=None`` (or 0) skips the marker filter.  Frames where a marker used is missing
    (inside a gap longer than ``rec.max_gap_s``) are NaN and ``valid`` is False there.
    """
    if method not in METHODS:
        raise ValueError(f"method '{method}' not one of {', '.join(METHODS)}")
    if sides is None:
        sides = available_sides(rec, method)
        if not sides:
            p = 'L/R'
            need = 'KNE, ANK' + (', THI, TIB' if method == 'pig' else '')
            raise MarkerError(rec.path, f'no side has the markers {method} needs ({need} with'
                              f' prefix {p})', marker='LKNE')
    n = rec.n_frames
    up = _vertical(rec)
    pelvis_names = ['LASI', 'RASI'] + (['SACR'] if 'SACR' in rec.markers else ['LPSI', 'RPSI'])
    has_pelvis = all(m in rec.markers for m in pelvis_names)
    names: set[str] = set()
    hip_src: dict[str, str] = {}
    for side in sides:
        p = PREFIX[side]
        names |= {p + 'KNE', p + 'ANK'}
        if method == 'pig':
            names |= set(pig.required_markers(side)) | set(pelvis_names)
            hip_src[side] = 'hjc_davis'
        else:
            hip = next((p + h for h in HIP_MARKERS if p + h in rec.markers), None)
            if hip is None and 'HIP' in rec.markers:
                hip = 'HIP'  # the thesis's single hip point (appendix code: HIP = marker 11)
            if hip is not None:
                names.add(hip)
                hip_src[side] = hip
            elif has_pelvis:
                names |= set(pelvis_names)
                hip_src[side] = 'hjc_davis'
            else:
                raise MarkerError(rec.path, 'three_point needs a hip (trochanter) marker or the'
                                  ' pelvis markers LASI, RASI, LPSI, RPSI', marker=p + 'HIP')
    if method == 'pig':
        for nm in names:
            rec.markers[nm]  # raises MarkerError naming the file and marker if unknown/empty
    need_hjc = 'hjc_davis' in hip_src.values()
    subj = resolve_subject(rec, subject) if need_hjc else None
    if has_pelvis:
        names |= set(pelvis_names)
    mk = _filtered(rec, names, cutoff_hz, order)
    fwd = sagittal_forward(mk, up, n)

    limb = None
    if need_hjc:
        assert subj is not None
        limb = pig.reconstruct(mk, subj, sides if method == 'pig' else ())

    axes = lab_axes(fwd, up)
    out = KneeAngles(time_s=rec.time_s.copy(), rate_hz=rec.rate_hz, sides=tuple(sides),
                     method=method, hip_point=hip_src, progression=axes)
    valid_all = np.ones(n, dtype=bool)
    for side in sides:
        p = PREFIX[side]
        if method == 'pig':
            assert limb is not None
            flex, _, _ = limb.knee_angles(side)
            hip_pt, knee_pt = limb.hjc[side], limb.kjc[side]
        else:
            if hip_src[side] == 'hjc_davis':
                assert limb is not None         # reconstructed whenever a side uses the Davis HJC
                hip_pt = limb.hjc[side]
            else:
                hip_pt = mk[hip_src[side]]
            knee_pt = mk[p + 'KNE']
            flex = three_point_flexion(hip_pt, knee_pt, mk[p + 'ANK'], fwd, up)
        thigh = inclination(hip_pt, knee_pt, fwd, up)
        ok = np.isfinite(flex) & np.isfinite(thigh)
        flex = np.where(ok, flex, np.nan)
        thigh = np.where(ok, thigh, np.nan)
        out.flexion_rad[side] = flex
        out.flexion_rate_rad_s[side] = derivative(flex, rec.rate_hz)
        out.thigh_inclination_rad[side] = thigh
        out.thigh_rate_rad_s[side] = derivative(thigh, rec.rate_hz)
        out.thigh_acc_rad_s2[side] = derivative(out.thigh_rate_rad_s[side], rec.rate_hz)
        out.valid_side[side] = ok
        hip_xy = np.stack([hip_pt @ axes[0], hip_pt @ axes[1]], axis=1)
        out.hip_sagittal_m[side] = np.where(ok[:, None], hip_xy, np.nan)
        out.hip_sagittal_m_s[side] = derivative(out.hip_sagittal_m[side], rec.rate_hz)
        valid_all &= ok
    out.valid = valid_all
    return out

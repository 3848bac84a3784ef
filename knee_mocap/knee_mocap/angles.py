"""Knee flexion and thigh inclination from a marker recording, for any marker set it knows.

The marker set (:mod:`knee_mocap.markersets`: Plug-in Gait, the OpenSim gait model, Stanford /
Rajagopal 2016, the MoCap Toolbox's, CAST clusters, or a user-written set) is recognised from the
labels when the recording is loaded; its landmarks answer to canonical labels (``LKNE``,
``RANM`` ...).  The method (``method='auto'``: the set's own, where its landmarks allow it):

* ``pig`` - the conventional gait model (:mod:`knee_mocap.pig`), flexion as Plug-in Gait;
  needs the subject's leg length, knee and ankle widths (C3D PROCESSING or a subject file).
* ``midpoint`` - knee and ankle centres at the midpoints of the lateral and medial epicondyles
  and malleoli, the hip centre from a hip-joint-centre landmark or the Harrington 2007
  regression; femur and tibia frames and the flexion of the tibia in the femur frame as Plug-in
  Gait builds them, so with its signs (:mod:`knee_mocap.landmarks`).  Landmarks the movement
  trial lacks are rebuilt from a static trial through their segment's cluster (CAST).  With
  ``knee_centre='functional'`` the knee centre is instead the point of the movement's
  functional flexion axis (SARA, thigh and shank clusters) nearest the epicondyle midpoint.
* ``three_point`` - the thesis's method (sections 4.4 and the appendix code): hip, knee and
  ankle points projected into the sagittal plane, the knee's interior angle by the law of
  cosines, flexion = 180 deg - interior angle, signed negative when the knee point lies
  behind the hip-ankle line (hyperextension; a flexed knee lies in front of it).  The hip point
  is a trochanter marker (``LHIP``/``RHIP`` or an alias), else a single ``HIP`` marker as in the
  thesis's appendix code, else a hip-joint-centre landmark, else the Plug-in Gait (Davis) hip
  joint centre when subject measurements exist and the Harrington one when not; knee and ankle
  points are the lateral ``KNE`` and ``ANK`` landmarks.  It is an estimate: no femur frame.
  ``auto`` falls back to it where the set's own method lacks landmarks, and says so
  (:attr:`KneeAngles.notes`).

Markers are low-pass filtered first (zero-phase Butterworth, :mod:`knee_mocap.filters`).  The
sagittal plane is spanned by the lab vertical and the pelvis's anterior axis projected onto the
floor (or the walking direction when there are no pelvis markers).  Thigh inclination is the angle
of the thigh long axis (hip point -> knee centre) from the downward vertical in that plane,
positive when the knee is in front of the hip (hip flexion), as the contract defines it.

Core module: SI units (rad, rad/s, rad/s^2), no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from knee_mocap import pig
from knee_mocap.errors import MarkerError, SubjectError
from knee_mocap.events import SIDES
from knee_mocap.filters import DEFAULT_CUTOFF_HZ, DEFAULT_ORDER, derivative, lowpass
from knee_mocap.landmarks import (MIN_CLUSTER_MARKERS, cluster_poses, functional_centre,
                                  harrington_hjc, midpoint_limb, rebuild, static_positions)
from knee_mocap.markersets import (HIP_LANDMARKS, METHOD_LANDMARKS, MarkerSet, builtin_sets,
                                   canonical, vocabulary)
from knee_mocap.recording import LabelDict, Recording, load_recording
from knee_mocap.subject import SubjectMeasurements, from_processing, missing_processing

#: knee-angle methods; 'auto' = the marker set's own where its landmarks allow it.
METHODS = ('auto', 'pig', 'midpoint', 'three_point')
PREFIX = pig.SIDE_PREFIX
#: names of a trochanter ("hip") marker per side for the three-point method (aliases also apply).
HIP_MARKERS = ('HIP', 'GTR', 'TROC')
#: knee centres of the midpoint method: the epicondyle midpoint, or the functional axis's point.
KNEE_CENTRES = ('epicondyles', 'functional')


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
    #: the marker set used (:mod:`knee_mocap.markersets` name and title)
    marker_set: str = ''
    marker_set_title: str = ''
    #: how the landmarks, the hip centre and the method were obtained, one sentence each
    notes: list[str] = field(default_factory=list)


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
    """The given subject, else the C3D PROCESSING measurements; the error names the values that
    are missing and what would give them."""
    if subject is not None:
        return subject
    missing = missing_processing(rec.subject)
    if missing:
        what = ', '.join(f'{field} (PROCESSING {vicon})' for vicon, field in missing)
        raise SubjectError(f'{rec.path}: Plug-in Gait needs the subject measurement(s) {what},'
                           ' which the file does not have: give a subject file (--subject,'
                           ' as `knee subject` writes it), type them on a terminal (knee angles'
                           ' asks), or use --method three_point (needs none)')
    return from_processing(rec.subject, source=f'{rec.path} PROCESSING')


def _filtered(rec: Recording, names: set[str], cutoff_hz: float | None, order: int) -> LabelDict:
    out = LabelDict(path=rec.path)
    for name in names:
        arr = rec.markers[name]
        out[name] = lowpass(arr, rec.rate_hz, cutoff_hz, order) if cutoff_hz else arr
    return out


def _marker_set(rec: Recording) -> MarkerSet:
    """The recording's marker set; Plug-in Gait (its canonical labels) when none was recognised."""
    return rec.marker_set.marker_set if rec.marker_set is not None else (
        builtin_sets()['plug_in_gait'])


class _Landmarks:
    """Where each landmark of a recording comes from: the movement trial, or a static trial
    through its segment's cluster (CAST).  The static trial is read only when a landmark is
    looked for there."""

    def __init__(self, rec: Recording, ms: MarkerSet,
                 static: Recording | str | Path | None = None) -> None:
        self.rec = rec
        self.ms = ms
        self._static_spec = None if isinstance(static, Recording) else static
        self._static: Recording | None = static if isinstance(static, Recording) else None

    @property
    def static(self) -> Recording | None:
        if self._static is None and self._static_spec is not None:
            self._static = load_recording(self._static_spec, marker_set=self.ms)
        return self._static

    def measured(self, lm: str, side: str) -> bool:
        return canonical(lm, side) in self.rec.markers

    def cluster(self, segment: str, side: str) -> tuple[str, ...]:
        """Technical markers of ``segment`` seen in both trials: the set's cluster markers, else
        (fewer than three of those) the segment's landmarks measured in both."""
        if self.static is None:
            return ()
        both = tuple(m for m in self.ms.cluster(segment, side)
                     if m in self.rec.markers and m in self.static.markers)
        if len(both) >= MIN_CLUSTER_MARKERS:
            return both
        labels: list[str] = []
        for lm, d in vocabulary().items():
            if d.segment == segment:
                on = SIDES if (segment == 'pelvis' and d.sided) else (side,)
                labels += [canonical(lm, s) for s in on]
        return tuple(lab for lab in dict.fromkeys(labels)
                     if lab in self.rec.markers and lab in self.static.markers)

    def from_static(self, lm: str, side: str) -> bool:
        if self.static is None or canonical(lm, side) not in self.static.markers:
            return False
        return len(self.cluster(vocabulary()[lm].segment, side)) >= MIN_CLUSTER_MARKERS

    def available(self, lm: str, side: str) -> bool:
        return self.measured(lm, side) or self.from_static(lm, side)

    def pelvis(self) -> bool:
        """ASIS of both sides and the sacrum (SACR or both PSIS) in the movement trial."""
        return (self.measured('ASI', 'left') and self.measured('ASI', 'right') and (
            self.measured('SACR', 'left') or (self.measured('PSI', 'left')
                                              and self.measured('PSI', 'right'))))

    def hip_marker(self, side: str) -> str | None:
        """The three-point method's trochanter marker (``LHIP``, an alias, or one ``HIP``)."""
        p = PREFIX[side]
        hit = next((p + h for h in HIP_MARKERS if p + h in self.rec.markers), None)
        return hit if hit is not None else ('HIP' if 'HIP' in self.rec.markers else None)

    def missing(self, method: str, side: str) -> str | None:
        """The first landmark ``method`` lacks on ``side`` ('hip' for a hip point), or None."""
        for lm in METHOD_LANDMARKS[method]:
            if not self.available(lm, side):
                return lm
        for hip in HIP_LANDMARKS[method]:
            if hip == 'pelvis' and self.pelvis():
                return None
            if hip == 'HIP' and self.hip_marker(side) is not None:
                return None
            if hip not in ('pelvis', 'HIP') and self.available(hip, side):
                return None
        return 'hip'

    def describe_missing(self, lm: str, side: str, method: str) -> tuple[str, str]:
        """(marker label to name, one-line reason) for a landmark ``method`` lacks."""
        if lm == 'hip':
            labels = [lab for h in HIP_LANDMARKS[method] if h != 'pelvis'
                      for lab in self.ms.labels(h, side)]
            return (labels[0] if labels else PREFIX[side] + 'ASI',
                    f'{method} needs a hip point on the {side} side: '
                    + ' or '.join([f'{h} ({vocabulary()[h].title})'
                                   for h in HIP_LANDMARKS[method] if h != 'pelvis']
                                  + ['the pelvis markers (ASIS both sides, PSIS or sacrum)']))
        names = self.ms.labels(lm, side)
        label = names[0] if names else canonical(lm, side)
        title = vocabulary()[lm].title
        where = (f"landmark {lm} ({title}, {side}) of marker set {self.ms.describe()}"
                 if names else f"landmark {lm} ({title}, {side}): marker set"
                 f" {self.ms.describe()} names no marker for it")
        if self.static is None:
            fix = ('give the static trial that has it (--static FILE, or static_trial in the'
                   ' subject file)' if names else 'use a marker set that names it'
                   ' (--marker-set FILE)')
            return label, f'{where} is not in the file; {method} needs it: {fix}'
        seg = vocabulary()[lm].segment
        if canonical(lm, side) in self.static.markers:
            return label, (f'{where} is in the static trial {self.static.path.name} but its'
                           f' {seg} cluster is not: fewer than {MIN_CLUSTER_MARKERS} {seg}'
                           ' markers seen in both trials')
        return label, (f'{where} is in neither the file nor the static trial'
                       f' {self.static.path.name}; {method} needs it')


def _choose(land: _Landmarks, method: str, sides: tuple[str, ...] | None
            ) -> tuple[str, tuple[str, ...], list[str]]:
    """The method and sides to compute, with a note when ``auto`` fell back to three-point.

    ``auto`` takes the set's own method where it has a side, else ``three_point``; nothing
    possible is an error naming the first landmark the set's own method lacks."""
    want = tuple(sides) if sides is not None else SIDES
    own = land.ms.method if method == 'auto' else method

    def lacking(m: str) -> tuple[str, str]:
        side = next(s for s in want if land.missing(m, s) is not None)
        return land.describe_missing(land.missing(m, side) or 'hip', side, m)

    candidates = [own] if method != 'auto' else list(dict.fromkeys([own, 'three_point']))
    for m in candidates:
        ok = tuple(s for s in want if land.missing(m, s) is None)
        if ok and (sides is None or ok == want):
            notes = [] if m == own else [
                f'only a three-point estimate (no femur frame): {lacking(own)[1]}']
            return m, ok, notes
    label, why = lacking(own)
    raise MarkerError(land.rec.path, why, marker=label)


def available_sides(rec: Recording, method: str, static: Recording | str | Path | None = None
                    ) -> tuple[str, ...]:
    """Sides whose landmarks ``method`` needs are present (in the file, or rebuildable from
    ``static``); for ``auto``, those of the method ``auto`` would choose."""
    ms = _marker_set(rec)
    land = _Landmarks(rec, ms, static)
    methods = [method] if method != 'auto' else [ms.method, 'three_point']
    for m in methods:
        ok = tuple(s for s in SIDES if land.missing(m, s) is None)
        if ok:
            return ok
    return ()


def _functional_clusters(land: _Landmarks, side: str) -> tuple[list[str], list[str]] | None:
    """Thigh and shank clusters for the functional knee centre, when both have three markers in
    both trials and the static trial has both epicondyles; else None."""
    st = land.static
    if st is None:
        return None
    if not all(canonical(lm, side) in st.markers for lm in ('KNE', 'KNM')):
        return None
    thigh = [m for m in land.ms.cluster('thigh', side) if m in land.rec.markers and m in st.markers]
    shank = [m for m in land.ms.cluster('shank', side) if m in land.rec.markers and m in st.markers]
    if min(len(thigh), len(shank)) < MIN_CLUSTER_MARKERS:
        return None
    return thigh, shank


def _functional_knee(land: _Landmarks, side: str, clusters: tuple[list[str], list[str]],
                     mk: LabelDict, n: int) -> tuple[np.ndarray, float] | None:
    """The knee centre on the movement's functional flexion axis (SARA), or None."""
    st = land.static
    assert st is not None
    thigh, shank = clusters
    epi = [canonical('KNE', side), canonical('KNM', side)]
    try:
        ref = static_positions(st.markers, thigh + shank + epi)
    except ValueError:
        return None
    prior = 0.5 * (ref[epi[0]] + ref[epi[1]])
    return functional_centre(cluster_poses({m: ref[m] for m in thigh}, mk, n),
                             cluster_poses({m: ref[m] for m in shank}, mk, n), prior)


def compute_knee_angles(rec: Recording, method: str = 'auto',
                        subject: SubjectMeasurements | None = None,
                        cutoff_hz: float | None = DEFAULT_CUTOFF_HZ, order: int = DEFAULT_ORDER,
                        sides: tuple[str, ...] | None = None,
                        static: Recording | str | Path | None = None,
                        knee_centre: str = 'epicondyles') -> KneeAngles:
    """Knee flexion, its rate, and thigh inclination (+ rate, acceleration) for each side.

    ``method``: one of :data:`METHODS` (``auto``: the recording's marker set's method, falling
    back to ``three_point`` where its landmarks are missing, noted in ``notes``).  ``static``: a
    static trial (file or :class:`Recording`) whose landmarks the movement lacks, rebuilt through
    their segment clusters (CAST).  ``subject``: Plug-in Gait measurements (default: the file's
    PROCESSING).  ``cutoff_hz=None`` (or 0) skips the marker filter.  Frames where a marker used
    is missing (inside a gap longer than ``rec.max_gap_s``) are NaN and ``valid`` is False there.
    A missing landmark is a :class:`MarkerError` naming its marker and what would provide it.
    ``knee_centre`` (method ``midpoint``): ``epicondyles``, the midpoint of the epicondyles; or
    ``functional``, the point of the movement's functional flexion axis (SARA, from the thigh
    and shank clusters, :func:`knee_mocap.landmarks.functional_centre`) nearest the static
    trial's epicondyle midpoint, where the static trial and both clusters allow it (else the
    midpoint, said in ``notes``).
    """
    if method not in METHODS:
        raise ValueError(f"method '{method}' not one of {', '.join(METHODS)}")
    if knee_centre not in KNEE_CENTRES:
        raise ValueError(f"knee_centre '{knee_centre}' not one of {', '.join(KNEE_CENTRES)}")
    ms = _marker_set(rec)
    land = _Landmarks(rec, ms, static)
    method, sides, notes = _choose(land, method, sides)
    if rec.marker_set is not None:
        notes.insert(0, f'marker set {ms.describe()}, {rec.marker_set.n_matched} of its labels'
                     ' in the file')
    n = rec.n_frames
    up = _vertical(rec)
    pelvis_names = ['LASI', 'RASI'] + (['SACR'] if 'SACR' in rec.markers else ['LPSI', 'RPSI'])
    has_pelvis = land.pelvis()
    try:
        subj: SubjectMeasurements | None = resolve_subject(rec, subject)
    except SubjectError:
        if method == 'pig':
            raise
        subj = None

    # which landmarks come from where
    names: set[str] = set(pelvis_names) if has_pelvis else set()
    wanted: dict[str, list[str]] = {}          # side -> landmarks used
    hip_src: dict[str, str] = {}
    for side in sides:
        lms = list(METHOD_LANDMARKS[method])
        if method == 'pig':
            hip_src[side] = 'hjc_davis'
        elif method == 'three_point' and land.hip_marker(side) is not None:
            hip_src[side] = str(land.hip_marker(side))
            names.add(hip_src[side])
        elif land.available('HJC', side):
            hip_src[side] = canonical('HJC', side)
            lms.append('HJC')
        else:
            hip_src[side] = 'hjc_davis' if (method == 'three_point' and subj is not None) else (
                'hjc_harrington')
        wanted[side] = lms
    static_lms: dict[tuple[str, str], list[str]] = {}   # (segment, side) -> landmarks to rebuild
    for side, lms in wanted.items():
        for lm in lms:
            if land.measured(lm, side):
                names.add(canonical(lm, side))
            else:
                seg = vocabulary()[lm].segment
                static_lms.setdefault((seg, side), []).append(lm)
                names.update(land.cluster(seg, side))
    functional = ({side: _functional_clusters(land, side) for side in sides}
                  if method == 'midpoint' and knee_centre == 'functional' else {})
    for side, clusters in functional.items():
        if clusters is None:
            notes.append(f'{side}: knee centre at the epicondyle midpoint (a functional centre needs'
                         ' the static trial with both epicondyles and thigh and shank clusters)')
        else:
            names.update(clusters[0] + clusters[1])
    if method == 'pig':
        for nm in names:
            rec.markers[nm]  # raises MarkerError naming the file and marker if unknown/empty
    mk = _filtered(rec, names, cutoff_hz, order)
    for (seg, side), lms in static_lms.items():
        st = land.static
        assert st is not None
        cluster = list(land.cluster(seg, side))
        cans = [canonical(lm, side) for lm in lms]
        try:
            ref = static_positions(st.markers, cluster + cans)
        except ValueError as exc:
            raise MarkerError(st.path, f'static trial: {exc}', marker=cans[0]) from None
        pts = rebuild({m: ref[m] for m in cluster}, {c: ref[c] for c in cans}, mk, n)
        for c, arr in pts.items():
            mk[c] = arr
        notes.append(f"{side}: {', '.join(lms)} rebuilt from the static trial {st.path.name}"
                     f" through the {seg} cluster {', '.join(cluster)} (CAST)")
    kjc_functional: dict[str, np.ndarray] = {}
    for side, clusters in functional.items():
        if clusters is not None:
            centre = _functional_knee(land, side, clusters, mk, n)
            if centre is None:
                notes.append(f'{side}: knee centre at the epicondyle midpoint (the movement has too'
                             ' little knee flexion to fix a functional axis)')
            else:
                kjc_functional[side] = centre[0]
                notes.append(f'{side}: knee centre on the functional flexion axis of the movement'
                             f' (SARA, thigh and shank clusters, conditioning {centre[1]:.2f}),'
                             " nearest the static trial's epicondyle midpoint")
    fwd = sagittal_forward(mk, up, n)

    hjc: dict[str, np.ndarray] = {}
    limb = None
    if method == 'pig' or 'hjc_davis' in hip_src.values():
        assert subj is not None
        limb = pig.reconstruct(mk, subj, sides if method == 'pig' else ())
        hjc.update(limb.hjc)
    if 'hjc_harrington' in hip_src.values():
        sacrum = mk['SACR'] if 'SACR' in mk else 0.5 * (mk['LPSI'] + mk['RPSI'])
        harr = harrington_hjc(mk['LASI'], mk['RASI'], sacrum)
        for side, src in hip_src.items():
            if src == 'hjc_harrington':
                hjc[side] = harr[side]
        notes.append('hip centre: Harrington 2007 regression from the pelvis markers'
                     ' (no subject measurements needed)')
    for side, src in hip_src.items():
        if src not in ('hjc_davis', 'hjc_harrington'):
            hjc[side] = mk[src]

    axes = lab_axes(fwd, up)
    out = KneeAngles(time_s=rec.time_s.copy(), rate_hz=rec.rate_hz, sides=tuple(sides),
                     method=method, hip_point=hip_src, progression=axes, marker_set=ms.name,
                     marker_set_title=ms.title, notes=notes)
    valid_all = np.ones(n, dtype=bool)
    for side in sides:
        p = PREFIX[side]
        hip_pt = hjc[side]
        if method == 'pig':
            assert limb is not None
            flex, _, _ = limb.knee_angles(side)
            knee_pt = limb.kjc[side]
        elif method == 'midpoint':
            knee_pt, _, femur, tibia = midpoint_limb(hip_pt, mk[p + 'KNE'], mk[p + 'KNM'],
                                                     mk[p + 'ANK'], mk[p + 'ANM'], side,
                                                     kjc_functional.get(side))
            flex = pig.cardan_yxz(femur, tibia)[0]
        else:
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

"""Recordings in other marker sets, made from a Plug-in Gait recording's joint centres.

Used by the tests (and to try a marker set or file layout without a lab's data): the Plug-in
Gait reconstruction (:func:`knee_mocap.pig.reconstruct`) of a movement and of its static trial
gives hip, knee and ankle centres and femur / tibia frames; from them each set's markers are
placed where that set puts them:

* lateral epicondyle / malleolus: the Plug-in Gait ``KNE`` / ``ANK`` markers themselves (the
  chord function puts them on the femur / tibia frame's lateral axis, half a joint width plus a
  marker radius from the centre); medial ones mirrored through the centre, so the midpoints are
  Plug-in Gait's knee and ankle centres;
* thigh and shank clusters: :data:`THIGH_CLUSTER` / :data:`SHANK_CLUSTER`, fixed offsets in the
  femur / tibia frame (a rigid plate);
* a hip-joint-centre virtual marker: the Davis hip centre;
* pelvis, heel and toe: the Plug-in Gait markers.

:func:`set_markers` returns one set's markers (labels as the set names them); a landmark the
set carries only in its static trial is left out of the movement (``static=False``).  Write
them with :func:`knee_mocap.readers.trc.write_trc`, :func:`knee_mocap.readers.nexus_csv.
write_nexus_csv` or :func:`toolbox_struct` + ``scipy.io.savemat``.

Core module: metres, no rclpy.
"""
from __future__ import annotations

import numpy as np

from knee_mocap.markersets import SIDE_LETTER, SIDES, builtin_sets
from knee_mocap.pig import LowerLimb, reconstruct
from knee_mocap.recording import Recording
from knee_mocap.subject import SubjectMeasurements, from_processing

#: cluster marker offsets (m) in the femur frame (x anterior, y to the left, z proximal), from the
#: knee centre; y is mirrored on the right so that the plate sits laterally on both legs.
THIGH_CLUSTER: tuple[tuple[float, float, float], ...] = (
    (0.02, 0.07, 0.20), (0.07, 0.06, 0.14), (-0.03, 0.08, 0.12), (0.04, 0.07, 0.24))
#: the same in the tibia frame, from the ankle centre.
SHANK_CLUSTER: tuple[tuple[float, float, float], ...] = (
    (0.03, 0.06, 0.25), (0.07, 0.05, 0.18), (-0.02, 0.07, 0.16), (0.05, 0.06, 0.30))
#: landmarks each set carries only in the static trial (the rest are in the movement too).
STATIC_ONLY: dict[str, tuple[str, ...]] = {
    'plug_in_gait': (),
    'opensim_gait': ('KNE', 'KNM', 'ANK', 'ANM'),
    'rajagopal': ('KNM', 'ANM', 'HJC'),
    'mocap_toolbox': (),
    'cast': ('HIP', 'KNE', 'KNM', 'ANK', 'ANM'),
}


def limb_of(rec: Recording, subject: SubjectMeasurements | None = None) -> LowerLimb:
    """Plug-in Gait joint centres and frames of both legs (subject: the file's PROCESSING)."""
    subj = subject or from_processing(rec.subject, source=f'{rec.path} PROCESSING')
    return reconstruct(rec.markers, subj, SIDES)


def _plate(origin: np.ndarray, axes: np.ndarray, offset: tuple[float, float, float],
           side: str) -> np.ndarray:
    """A marker fixed at ``offset`` (y mirrored on the right) in frames ``axes`` (n, 3, 3)."""
    mirror = np.array([1.0, 1.0 if side == 'left' else -1.0, 1.0])
    return origin + np.einsum('nij,j->ni', axes, np.asarray(offset) * mirror)


def landmark_positions(rec: Recording, limb: LowerLimb) -> dict[tuple[str, str], np.ndarray]:
    """(landmark, side) -> (n, 3) positions of every landmark of the vocabulary."""
    out: dict[tuple[str, str], np.ndarray] = {}
    m = rec.markers
    sacrum = 0.5 * (np.asarray(m['LPSI']) + np.asarray(m['RPSI']))
    for side in SIDES:
        p = SIDE_LETTER[side]
        kne, ank = np.asarray(m[p + 'KNE']), np.asarray(m[p + 'ANK'])
        out.update({
            ('ASI', side): np.asarray(m[p + 'ASI']), ('PSI', side): np.asarray(m[p + 'PSI']),
            ('SACR', side): sacrum, ('HJC', side): limb.hjc[side],
            ('THI', side): np.asarray(m[p + 'THI']), ('TIB', side): np.asarray(m[p + 'TIB']),
            ('KNE', side): kne, ('KNM', side): 2.0 * limb.kjc[side] - kne,
            ('ANK', side): ank, ('ANM', side): 2.0 * limb.ajc[side] - ank,
            ('HEE', side): np.asarray(m[p + 'HEE']), ('TOE', side): np.asarray(m[p + 'TOE']),
            # a trochanter point: 8 cm lateral of the hip centre in the femur frame
            ('HIP', side): limb.hjc[side] + (0.08 if side == 'left' else -0.08)
            * limb.femur[side].y,
        })
    return out


def set_markers(rec: Recording, set_name: str, static: bool,
                subject: SubjectMeasurements | None = None, leave_out: tuple[str, ...] = ()
                ) -> dict[str, np.ndarray]:
    """The markers of built-in set ``set_name`` (its own labels, first label of each landmark)
    for the recording ``rec``; ``static=False`` leaves out the set's static-only landmarks,
    ``leave_out`` more landmarks."""
    ms = builtin_sets()[set_name]
    limb = limb_of(rec, subject)
    pos = landmark_positions(rec, limb)
    out: dict[str, np.ndarray] = {}
    for lm, per_side in ms.landmarks.items():
        if (not static and lm in STATIC_ONLY[set_name]) or lm in leave_out:
            continue
        for side, labels in per_side.items():
            out.setdefault(labels[0], pos[(lm, side)])
    for seg, per_side in ms.clusters.items():
        if seg == 'foot':
            continue
        for side, labels in per_side.items():
            frames = limb.femur[side] if seg == 'thigh' else limb.tibia[side]
            origin = limb.kjc[side] if seg == 'thigh' else limb.ajc[side]
            offs = THIGH_CLUSTER if seg == 'thigh' else SHANK_CLUSTER
            for label, off in zip(labels, offs):
                out[label] = _plate(origin, frames.axes, off, side)
    return out


def toolbox_struct(markers: dict[str, np.ndarray], rate_hz: float, name: str
                   ) -> dict[str, object]:
    """A MoCap Toolbox ``'MoCap data'`` structure (mm) for ``scipy.io.savemat``."""
    names = list(markers)
    n = next(iter(markers.values())).shape[0]
    data = np.concatenate([markers[k] * 1000.0 for k in names], axis=1)
    return {'type': 'MoCap data', 'filename': name, 'nFrames': float(n), 'nCameras': 8.0,
            'nMarkers': float(len(names)), 'freq': float(rate_hz), 'nAnalog': 0.0,
            'anaFreq': 0.0, 'timederOrder': 0.0,
            'markerName': np.array(names, dtype=object).reshape(-1, 1), 'data': data,
            'analogdata': np.zeros((0, 0)), 'other': {'descr': 'synthetic', 'fileType': 'c3d'}}

"""Landmark geometry for marker sets other than Plug-in Gait: CAST, Harrington hip, midpoint centres.

* **CAST** (Cappozzo et al. 1995, "Position and orientation in space of bones during movement:
  anatomical frame definition and determination", Clin Biomech 10:171-178): an anatomical
  landmark seen only in the static trial is stored relative to its segment's cluster of technical
  markers there, and rebuilt in every frame of the movement.  The cluster's pose in each frame is
  the least-squares rigid transform of its static shape onto the frame's markers (Soderkvist &
  Wedin 1993, "Determining the movements of the skeleton using well-configured markers",
  J Biomech 26:1473; the SVD solution), using the cluster markers seen in that frame (at least
  three).  Storing the landmark in a technical frame of the cluster and rebuilding it is the
  same operation; the least-squares fit uses every marker of the cluster.
* **Functional knee centre** (SARA, Ehrig et al. 2007, "A survey of formal methods for
  determining functional joint axes", J Biomech 40:2150-2157): the flexion axis fixed in both
  the thigh and the shank cluster, by least squares over the movement's frames; the knee centre
  is its point nearest the static trial's epicondyle midpoint (:func:`functional_centre`).
* **Harrington hip joint centre** (Harrington et al. 2007, "Prediction of the hip joint centre in
  adults, children, and patients with cerebral palsy based on magnetic resonance imaging",
  J Biomech 40:595-602): in the pelvis frame (origin mid-ASIS), from the pelvis width PW
  (inter-ASIS distance) and depth PD (mid-ASIS to mid-PSIS / sacrum), medians over the trial:
  posterior 0.24 PD + 9.9 mm, inferior 0.30 PW + 10.9 mm, lateral 0.33 PW + 7.3 mm.  It needs no
  subject measurement.
* **Midpoint joint centres**: knee centre at the midpoint of the lateral and medial femoral
  epicondyles, ankle centre at the midpoint of the malleoli (the OpenSim gait-model and CAST
  convention); the femur and tibia frames are then built as Plug-in Gait builds them
  (:func:`knee_mocap.pig.segment_frame`: z distal -> proximal centre, x anterior, normal to the
  plane of the two centres and the lateral landmark), so the flexion of the tibia in the femur
  frame has Plug-in Gait's sign.

Core module: metres, vectorised over frames (``(n, 3)`` arrays), no rclpy.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from knee_mocap.pig import Frames, pelvis_frame, segment_frame

#: Harrington et al. 2007 regression, m: (coefficient of PD or PW, constant), in the pelvis frame.
HARRINGTON_POSTERIOR = (0.24, 0.0099)   # x = -(0.24 PD + 9.9 mm)
HARRINGTON_INFERIOR = (0.30, 0.0109)    # z = -(0.30 PW + 10.9 mm)
HARRINGTON_LATERAL = (0.33, 0.0073)     # |y| = 0.33 PW + 7.3 mm
#: fewest markers of a cluster that fix its pose in a frame.
MIN_CLUSTER_MARKERS = 3
#: least conditioning (fifth / first singular value) of the functional-axis system that fixes the
#: knee axis: a hinge moved through 30 deg gives 0.09, through 60 deg 0.18 (the Rajagopal walk 0.19).
MIN_AXIS_CONDITION = 0.1


def harrington_hjc(lasi: np.ndarray, rasi: np.ndarray, sacrum: np.ndarray
                   ) -> dict[str, np.ndarray]:
    """Harrington 2007 hip joint centres (lab frame, m) of both sides."""
    pelvis = pelvis_frame(lasi, rasi, sacrum)
    with np.errstate(invalid='ignore'):
        pw = float(np.nanmedian(np.linalg.norm(lasi - rasi, axis=1)))
        pd = float(np.nanmedian(np.linalg.norm(pelvis.origin - sacrum, axis=1)))
    x = -(HARRINGTON_POSTERIOR[0] * pd + HARRINGTON_POSTERIOR[1])
    z = -(HARRINGTON_INFERIOR[0] * pw + HARRINGTON_INFERIOR[1])
    y = HARRINGTON_LATERAL[0] * pw + HARRINGTON_LATERAL[1]
    return {side: pelvis.origin + x * pelvis.x + sign * y * pelvis.y + z * pelvis.z
            for side, sign in (('left', 1.0), ('right', -1.0))}


def static_positions(markers: Mapping[str, np.ndarray], names: list[str]) -> dict[str, np.ndarray]:
    """Median position of each named marker over the static frames where all of them are seen.

    Raises ``ValueError`` if no frame has all of them.
    """
    arrays = [np.asarray(markers[n], dtype=float) for n in names]
    ok = np.logical_and.reduce([np.all(np.isfinite(a), axis=1) for a in arrays])
    if not ok.any():
        raise ValueError(f"no static frame shows all of {', '.join(names)}")
    return {n: np.median(a[ok], axis=0) for n, a in zip(names, arrays)}


def rigid_fit(ref: np.ndarray, cur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation ``R (n,3,3)`` and translation ``t (n,3)`` taking the reference
    shape ``ref (k,3)`` onto each frame's ``cur (n,k,3)`` (SVD; no reflection)."""
    ref_mean = ref.mean(axis=0)
    cur_mean = cur.mean(axis=1)
    h = np.einsum('ki,nkj->nij', ref - ref_mean, cur - cur_mean[:, None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum('nji,nkj->nik', vt, u)))
    d[d == 0] = 1.0
    dm = np.zeros_like(h)
    dm[:, 0, 0] = 1.0
    dm[:, 1, 1] = 1.0
    dm[:, 2, 2] = d
    r = np.einsum('nji,njk,nlk->nil', vt, dm, u)
    t = cur_mean - np.einsum('nij,j->ni', r, ref_mean)
    return r, t


def cluster_poses(static_cluster: Mapping[str, np.ndarray], motion: Mapping[str, np.ndarray],
                  n: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a cluster in each of the ``n`` frames: the least-squares rigid transform
    (``R (n,3,3)``, ``t (n,3)``) of its static shape (``static_cluster`` name -> static position)
    onto the frame's markers seen (``motion`` name -> (n, 3)), NaN in frames with fewer than
    three."""
    names = list(static_cluster)
    cur = np.stack([np.asarray(motion[m], dtype=float) for m in names], axis=1)   # (n, k, 3)
    ref = np.stack([static_cluster[m] for m in names])                            # (k, 3)
    seen = np.all(np.isfinite(cur), axis=2)                                        # (n, k)
    rot = np.full((n, 3, 3), np.nan)
    trans = np.full((n, 3), np.nan)
    for mask in {tuple(row) for row in seen}:
        cols = np.flatnonzero(mask)
        if cols.size < MIN_CLUSTER_MARKERS:
            continue
        frames = np.flatnonzero(np.all(seen == np.array(mask), axis=1))
        rot[frames], trans[frames] = rigid_fit(ref[cols], cur[np.ix_(frames, cols)])
    return rot, trans


def rebuild(static_cluster: Mapping[str, np.ndarray], static_points: Mapping[str, np.ndarray],
            motion: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """CAST: the ``static_points`` (landmark -> static position), rebuilt in each of the ``n``
    frames of the movement from the cluster markers (``static_cluster`` name -> static position,
    ``motion`` name -> (n, 3)).  NaN in frames with fewer than three cluster markers."""
    rot, trans = cluster_poses(static_cluster, motion, n)
    pts = np.stack([static_points[p] for p in static_points])                     # (p, 3)
    out = np.einsum('nij,pj->npi', rot, pts) + trans[:, None, :]
    return {p: out[:, k, :] for k, p in enumerate(static_points)}


def functional_centre(proximal: tuple[np.ndarray, np.ndarray], distal: tuple[np.ndarray, np.ndarray],
                      prior: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Knee centre on the functional flexion axis (SARA, Ehrig et al. 2007, "A survey of formal
    methods for determining functional joint axes", J Biomech 40:2150-2157).

    ``proximal`` and ``distal`` are the two clusters' poses (:func:`cluster_poses`, both
    relative to the static trial's coordinates).  SARA finds the axis fixed in both clusters:
    points ``c1``, ``c2`` (static coordinates) with ``R1 c1 + t1 = R2 c2 + t2`` in every frame,
    by least squares; the singular direction of that system is the axis.  Along the axis the
    point nearest ``prior`` (the static trial's epicondyle midpoint, in both clusters) is taken.
    Returns the centre in every frame (the mean of its two cluster positions where both are
    seen, else the one seen) and the axis's conditioning (fifth / first singular value), or
    None when the movement does not fix the axis (fewer than 10 frames or conditioning below
    :data:`MIN_AXIS_CONDITION`, i.e. too little knee flexion)."""
    r1, t1 = proximal
    r2, t2 = distal
    both = np.all(np.isfinite(t1), axis=1) & np.all(np.isfinite(t2), axis=1)
    if both.sum() < 10:
        return None
    a = np.concatenate([r1[both], -r2[both]], axis=2).reshape(-1, 6)
    b = (t2[both] - t1[both]).reshape(-1)
    lam, vec = np.linalg.eigh(a.T @ a)          # ascending; lam = singular values squared
    condition = float(np.sqrt(max(lam[1], 0.0) / lam[-1]))
    if condition < MIN_AXIS_CONDITION:
        return None
    atb = a.T @ b
    x = vec[:, 1:] @ ((vec[:, 1:].T @ atb) / lam[1:])   # the least-squares point, axis left out
    axis = vec[:, 0]
    x = x + axis * (axis @ (np.concatenate([prior, prior]) - x))
    k1 = np.einsum('nij,j->ni', r1, x[:3]) + t1
    k2 = np.einsum('nij,j->ni', r2, x[3:]) + t2
    centre = np.where(np.isfinite(k1) & np.isfinite(k2), 0.5 * (k1 + k2),
                      np.where(np.isfinite(k1), k1, k2))
    return centre, condition


def midpoint_limb(hjc: np.ndarray, kne: np.ndarray, knm: np.ndarray, ank: np.ndarray,
                  anm: np.ndarray, side: str, kjc: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, Frames, Frames]:
    """Knee and ankle centres as epicondyle / malleolus midpoints (or the knee centre ``kjc``
    given, e.g. :func:`functional_centre`), with the femur and tibia frames
    (:func:`knee_mocap.pig.segment_frame`, the lateral landmark fixing x)."""
    if kjc is None:
        kjc = 0.5 * (kne + knm)
    ajc = 0.5 * (ank + anm)
    femur = segment_frame(kjc, hjc, kne, side)
    tibia = segment_frame(ajc, kjc, ank, side)
    return kjc, ajc, femur, tibia

"""Lower-limb inverse dynamics as Plug-in Gait computes it: ankle, knee and hip loads.

Pure core module (no rclpy).  SI units, lab frame of the recording, vectorised over frames.

Method (Newton-Euler from the ground up; Winter 2009, ch. 5; Vicon Plug-in Gait reference guide,
"Kinetic modelling"; pyCGM2's CGM1 implementation, which reproduces Plug-in Gait):

* Segments: foot (ankle joint centre -> TOE marker), shank (knee -> ankle joint centre), thigh
  (hip -> knee joint centre), rigid, with the joint centres and the femur/tibia frames of
  :mod:`knee_mocap.pig`.  The foot's frame: z from the toe to the ankle centre, y the tibia's
  flexion axis made orthogonal, x = y x z.
* Segment parameters (:data:`PIG_SEGMENTS`): Dempster's masses (fraction of body mass) and centre
  of mass positions (fraction of the segment length from the proximal joint), and Plug-in Gait's
  radii of gyration, which are Dempster's values *about the proximal joint* applied about the
  centre of mass (the table pyCGM2 documents as Plug-in Gait's; Dempster's about-the-centre values
  would be 0.475, 0.302 and 0.323).  The longitudinal moment of inertia is zero, as in Plug-in Gait.
* Derivatives: central differences of the trajectories as stored (numpy.gradient); angular
  velocity from the rotation matrices, ``[w]x = dR/dt R^T``; no extra filter on markers or forces
  unless ``cutoff_hz`` is given (then the same zero-phase Butterworth on both, so that forces and
  accelerations stay aligned in time).
* Output as Plug-in Gait reports it: the internal moment the proximal segment applies to the
  distal one, per kilogram of body mass, expressed in the distal segment's frame, with Plug-in
  Gait's components and signs: X = flexion/extension (ankle plantarflexor +, knee extensor +,
  hip extensor +), Y = ab/adduction, Z = rotation (Y and Z mirrored on the right so that they read
  the same on both legs); joint force on the distal segment in its frame; joint power
  ``M . (w_distal - w_proximal)`` in W/kg (3-D).

Measured against Vicon's own outputs for the bundled walk and the stairs trial: see
``docs/kinetics.md`` and the tests in ``test/test_kinetics.py``.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from knee_mocap.accel import STANDARD_GRAVITY_M_S2
from knee_mocap.events import SIDE_PREFIX, SIDES, GaitEvent
from knee_mocap.filters import derivative, lowpass
from knee_mocap.pig import Frames, LowerLimb

if TYPE_CHECKING:
    from pathlib import Path

    from knee_mocap.forceplate import FootLoads, GroundReactions
    from knee_mocap.recording import Recording
    from knee_mocap.subject import SubjectMeasurements

__all__ = ['JOINTS', 'PIG_POINT_RATE_METHOD', 'PIG_SEGMENTS', 'GroundLoad', 'JointKinetics',
           'RecordingKinetics', 'SegmentParameters', 'angular_velocity', 'compute_kinetics',
           'foot_frame', 'inverse_dynamics', 'segment_wrench']

#: The joints, distal first, each with its distal segment's name.
JOINTS: tuple[str, ...] = ('ankle', 'knee', 'hip')


@dataclass(frozen=True)
class SegmentParameters:
    """Body-segment parameters of one segment, as fractions (Dempster 1955; Plug-in Gait)."""

    mass_fraction: float         # of body mass
    com_fraction: float          # of the segment length, from the proximal joint centre
    gyration_ratio: float        # radius of gyration / segment length (transverse axes)


#: Plug-in Gait's lower-limb table (pyCGM2 ``bodySegmentParameters.Bsp.TABLE``, CGM1).
PIG_SEGMENTS: dict[str, SegmentParameters] = {
    'foot': SegmentParameters(0.0145, 0.500, 0.690),
    'shank': SegmentParameters(0.0465, 0.433, 0.528),
    'thigh': SegmentParameters(0.1000, 0.433, 0.540),
}

#: How the plate signal is brought to the point rate for Plug-in Gait's kinetics: the analog
#: samples centred on each frame's instant (knee_mocap.forceplate; it reproduces Vicon's
#: ``<side>GroundReactionForce`` on tests/data/vicon-pig-walk to 1e-5 N).
PIG_POINT_RATE_METHOD = 'centred'

#: Frames left undefined at each end of a recording: the second derivative there comes from
#: one-sided differences (Plug-in Gait leaves the first and last four frames out).
EDGE_FRAMES = 2


class NoForcePlatesError(ValueError):
    """The recording holds no ground reactions, so no kinetics (one line, naming the file)."""


#: Gravity in a z-up lab (m/s^2).
_GRAVITY_UP_M_S2 = STANDARD_GRAVITY_M_S2

#: Plug-in Gait's (X, Y, Z) components from the distal frame's (x, y, z) components:
#: X = sign_x * M.y (flexion axis), Y = M.x, Z = M.z; Y and Z negated on the right.
_PIG_FLEXION_SIGN: dict[str, float] = {'ankle': 1.0, 'knee': -1.0, 'hip': 1.0}


class GroundLoad(Protocol):
    """The ground reaction on one foot at the point rate, lab frame (zero force in swing)."""

    force_n: np.ndarray          # (n, 3) force of the ground on the foot
    cop_m: np.ndarray            # (n, 3) centre of pressure, NaN where unloaded
    free_moment_nm: np.ndarray   # (n, 3) torque about the centre of pressure


@dataclass
class JointKinetics:
    """Inverse-dynamics results for the sides computed.

    ``moment_nm_per_kg[side][joint]`` (n, 3): Plug-in Gait's X, Y, Z (see the module docstring);
    ``force_n[side][joint]`` (n, 3): force of the proximal on the distal segment, distal frame
    (x anterior, y left, z proximal); ``power_w_per_kg[side][joint]`` (n,);
    ``ankle_wrench_shank[side]``: ``(force_n, moment_nm)`` (n, 3) each, the load the foot applies
    to the shank at the ankle joint centre, in the tibia frame (x anterior, y left, z proximal);
    ``ground_wrench_ankle[side]``: ``(force_n, moment_nm)`` (n, 3) each, the ground's load on the
    foot reduced to the ankle joint centre (free moment included), lab frame (what a model whose
    foot is rigid to the shank applies at its ankle: knee_model.inputs).
    """

    time_s: np.ndarray
    body_mass_kg: float
    sides: tuple[str, ...]
    moment_nm_per_kg: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    force_n: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    power_w_per_kg: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    ankle_wrench_shank: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    ground_wrench_ankle: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid='ignore', divide='ignore'):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def foot_frame(ajc: np.ndarray, toe: np.ndarray, tibia: Frames) -> Frames:
    """The foot's frame: origin at the ankle centre, z toe -> ankle, y the tibia's y made normal."""
    z = _unit(ajc - toe)
    x = _unit(np.cross(tibia.y, z))
    y = np.cross(z, x)
    return Frames(origin=ajc, axes=np.stack([x, y, z], axis=2))


def angular_velocity(axes: np.ndarray, rate_hz: float) -> np.ndarray:
    """Angular velocity (n, 3) in the lab frame of frames ``axes`` (n, 3, 3): [w]x = dR/dt R^T."""
    n = axes.shape[0]
    rdot = derivative(axes.reshape(n, 9), rate_hz).reshape(n, 3, 3)
    w = rdot @ np.transpose(axes, (0, 2, 1))
    return 0.5 * np.stack([w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0],
                           w[:, 1, 0] - w[:, 0, 1]], axis=1)


def _to_local(axes: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum('nji,nj->ni', axes, v)


def segment_wrench(mass_kg: float, com: np.ndarray, axes: np.ndarray, inertia_kg_m2: np.ndarray,
                   rate_hz: float, distal_force_n: np.ndarray, distal_moment_nm: np.ndarray,
                   distal_point: np.ndarray, proximal_point: np.ndarray,
                   up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Newton-Euler for one rigid segment: the force and moment at ``proximal_point``.

    ``distal_force_n``/``distal_moment_nm`` (n, 3) are applied to the segment at
    ``distal_point`` (the moment is a free couple); ``inertia_kg_m2`` (3,) is the principal
    inertia about the centre of mass in the segment frame ``axes``; ``up`` (3,) the lab's unit
    vertical.  Returns what the proximal neighbour applies to the segment (lab frame).
    """
    acc = derivative(derivative(com, rate_hz), rate_hz)
    w = angular_velocity(axes, rate_hz)
    alpha = derivative(w, rate_hz)
    w_l, alpha_l = _to_local(axes, w), _to_local(axes, alpha)
    dh_l = inertia_kg_m2 * alpha_l + np.cross(w_l, inertia_kg_m2 * w_l)
    dh = np.einsum('nij,nj->ni', axes, dh_l)
    gravity = -_GRAVITY_UP_M_S2 * up
    f_prox = mass_kg * (acc - gravity) - distal_force_n
    m_prox = (dh - distal_moment_nm - np.cross(distal_point - com, distal_force_n)
              - np.cross(proximal_point - com, f_prox))
    return f_prox, m_prox


def _segment(params: SegmentParameters, body_mass_kg: float, proximal: np.ndarray,
             distal: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre-of-mass trajectory and principal inertia (3,) of one segment.

    The segment is rigid: its length is the mean joint-centre distance over the recording and
    its centre of mass a fixed distance from the proximal joint along the segment axis (as
    Plug-in Gait places it in the segment frame), not a fraction of each frame's distance,
    which skin movement changes from frame to frame.
    """
    length = float(np.nanmean(np.linalg.norm(proximal - distal, axis=1)))
    mass = params.mass_fraction * body_mass_kg
    com = proximal + params.com_fraction * length * _unit(distal - proximal)
    transverse = mass * (params.gyration_ratio * length) ** 2
    return mass, com, np.array([transverse, transverse, 0.0])


def _pig_components(joint: str, side: str, m_local: np.ndarray) -> np.ndarray:
    mirror = -1.0 if side == 'right' else 1.0
    return np.stack([_PIG_FLEXION_SIGN[joint] * m_local[:, 1], mirror * m_local[:, 0],
                     mirror * m_local[:, 2]], axis=1)


def _filtered(x: np.ndarray, rate_hz: float, cutoff_hz: float | None) -> np.ndarray:
    return lowpass(x, rate_hz, cutoff_hz) if cutoff_hz else x


def inverse_dynamics(limb: LowerLimb, toe: Mapping[str, np.ndarray],
                     ground: Mapping[str, GroundLoad], body_mass_kg: float, rate_hz: float,
                     time_s: np.ndarray, up: np.ndarray, cutoff_hz: float | None = None
                     ) -> JointKinetics:
    """Ankle, knee and hip loads for the sides in ``ground`` (each needs ``toe[side]``).

    ``limb`` holds the joint centres and femur/tibia frames (already computed from markers
    filtered or not, as the caller chose); ``cutoff_hz`` filters the ground loads and the joint
    centres used for accelerations alike.  A frame without a valid centre of pressure but with
    force is an error of the caller (the force-plate layer never passes one).
    """
    if not (np.isfinite(body_mass_kg) and body_mass_kg > 0):
        raise ValueError(f'body mass must be positive, got {body_mass_kg}')
    out = JointKinetics(time_s=np.asarray(time_s, dtype=float), body_mass_kg=float(body_mass_kg),
                        sides=tuple(ground))
    up = np.asarray(up, dtype=float)
    for side, load in ground.items():
        ajc, kjc, hjc = (_filtered(p[side], rate_hz, cutoff_hz)
                         for p in (limb.ajc, limb.kjc, limb.hjc))
        toe_s = _filtered(toe[side], rate_hz, cutoff_hz)
        tibia, femur = limb.tibia[side], limb.femur[side]
        foot = foot_frame(ajc, toe_s, tibia)
        force = _filtered(np.asarray(load.force_n, dtype=float), rate_hz, cutoff_hz)
        loaded = np.any(force != 0.0, axis=1)
        cop = np.where(loaded[:, None], np.nan_to_num(np.asarray(load.cop_m, dtype=float)), ajc)
        free = np.asarray(load.free_moment_nm, dtype=float)
        # the ground's wrench on the foot, reduced to the ankle centre
        m_ground = np.cross(cop - ajc, force) + free
        out.ground_wrench_ankle[side] = (force, m_ground)

        wrenches: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        f_dist, m_dist, p_dist = force, m_ground, ajc
        chain = (('ankle', 'foot', ajc, toe_s, foot.axes),
                 ('knee', 'shank', kjc, ajc, tibia.axes),
                 ('hip', 'thigh', hjc, kjc, femur.axes))
        for joint, name, prox, dist, axes in chain:
            mass, com, inertia = _segment(PIG_SEGMENTS[name], body_mass_kg, prox, dist)
            f_p, m_p = segment_wrench(mass, com, axes, inertia, rate_hz, f_dist, m_dist,
                                      p_dist, prox, up)
            wrenches[joint] = (f_p, m_p)
            f_dist, m_dist, p_dist = -f_p, -m_p, prox     # what this segment applies upwards

        w_foot = angular_velocity(foot.axes, rate_hz)
        w_shank = angular_velocity(tibia.axes, rate_hz)
        w_thigh = angular_velocity(femur.axes, rate_hz)
        w_pelvis = angular_velocity(limb.pelvis.axes, rate_hz)
        rel = {'ankle': w_foot - w_shank, 'knee': w_shank - w_thigh, 'hip': w_thigh - w_pelvis}
        distal_axes = {'ankle': foot.axes, 'knee': tibia.axes, 'hip': femur.axes}
        out.moment_nm_per_kg[side], out.force_n[side], out.power_w_per_kg[side] = {}, {}, {}
        for joint in JOINTS:
            f_j, m_j = wrenches[joint]
            axes = distal_axes[joint]
            out.moment_nm_per_kg[side][joint] = _pig_components(
                joint, side, _to_local(axes, m_j)) / body_mass_kg
            out.force_n[side][joint] = _to_local(axes, f_j)
            out.power_w_per_kg[side][joint] = np.einsum('ni,ni->n', m_j, rel[joint]) / body_mass_kg
        f_a, m_a = wrenches['ankle']
        out.ankle_wrench_shank[side] = (_to_local(tibia.axes, -f_a), _to_local(tibia.axes, -m_a))
    return out


# ----------------------------------------------------------------------------- a recording
@dataclass
class RecordingKinetics:
    """Inverse dynamics of a recording with the ground loads it used.

    ``valid[side]`` (n,): frames whose loads are defined -- the markers are there, the frame is
    not in a stance left out by the force-plate layer (a foot partly off a plate, both feet on
    one plate, ...; ``feet.exclusions`` says which and why), not in a stance off the plates
    (:func:`unmeasured_stance`) and not one of the :data:`EDGE_FRAMES` at either end.  Outputs
    are NaN elsewhere.
    """

    joints: JointKinetics
    feet: FootLoads
    valid: dict[str, np.ndarray]
    lab_axes: np.ndarray          # rows: the contract's lab x (walking), y (up), z (right)


def compute_kinetics(rec: Recording, subject: SubjectMeasurements | None = None,
                     sides: tuple[str, ...] | None = None,
                     point_rate_method: str = PIG_POINT_RATE_METHOD,
                     cutoff_hz: float | None = None, threshold_n: float | None = None,
                     forces: str | Path | GroundReactions | None = None) -> RecordingKinetics:
    """Ground reactions per foot and ankle/knee/hip loads for a Plug-in Gait recording.

    ``subject``: the measurements (default: the C3D's PROCESSING values); the body mass is
    required.  ``cutoff_hz``: one zero-phase low-pass for markers and forces (default none, as
    Plug-in Gait on trajectories Nexus has already filtered).  ``forces``: the ground reactions
    from another file than the markers (an OpenSim external-loads ``.mot``, a Nexus CSV with a
    Devices section, a C3D; or its :func:`knee_mocap.forceplate.load_ground_reactions`), on the
    markers' clock and in their lab frame (:func:`knee_mocap.forceplate.check_time_base`);
    default: the plates of ``rec``'s own file.  Raises :class:`knee_mocap.errors.SubjectError`
    / ``MarkerError`` (one line, naming what is missing), ``FormatError`` when the force file's
    time base or frame differ from the markers', and :class:`NoForcePlatesError` when there
    are no force plates.
    """
    from knee_mocap.angles import lab_axes, resolve_subject, sagittal_forward
    from knee_mocap.errors import MarkerError, SubjectError
    from knee_mocap.forceplate import (GroundReactions, assign_feet, check_time_base,
                                       load_ground_reactions)
    from knee_mocap.pig import reconstruct, required_markers

    thr = {} if threshold_n is None else {'threshold_n': threshold_n}
    if isinstance(forces, GroundReactions):
        grf = forces
    else:
        grf = load_ground_reactions(rec if forces is None else forces, **thr)
    if forces is not None:
        check_time_base(rec, grf)
    if grf.empty:
        raise NoForcePlatesError(f'{grf.message or f"no force plates in {rec.path}"}: kinetics needs'
                                 ' ground reactions (C3D FORCE_PLATFORM, a Nexus CSV Devices'
                                 ' section, or a separate force file such as an OpenSim'
                                 ' external-loads .mot: knee kinetics --forces)')
    subj = resolve_subject(rec, subject)
    mass = subj.body_mass_kg
    if mass is None or not (np.isfinite(mass) and mass > 0):
        raise SubjectError(f'{rec.path}: kinetics needs the body mass (PROCESSING:Bodymass or'
                           " 'body_mass_kg' in the --subject file)")
    if sides is None:
        sides = tuple(s for s in SIDES if all(m in rec.markers for m in
                                              required_markers(s) + (SIDE_PREFIX[s] + 'TOE',)))
        if not sides:
            needed = required_markers('left') + ('LTOE',)
            missing = next((m for m in needed if m not in rec.markers), needed[-1])
            raise MarkerError(rec.path, 'no side has the markers kinetics needs (Plug-in Gait'
                              ' LASI, RASI and THI, KNE, TIB, ANK, TOE with prefix L/R)',
                              marker=missing)
    names = {'LASI', 'RASI'} | ({'SACR'} if 'SACR' in rec.markers else {'LPSI', 'RPSI'})
    for side in sides:
        names |= set(required_markers(side)) | {SIDE_PREFIX[side] + 'TOE'}
    markers = {m: (lowpass(rec.markers[m], rec.rate_hz, cutoff_hz) if cutoff_hz
                   else np.asarray(rec.markers[m])) for m in sorted(names)}
    limb = reconstruct(markers, subj, sides)
    up = np.zeros(3)
    up[rec.up_axis] = 1.0
    axes = lab_axes(sagittal_forward(rec.markers, up, rec.n_frames), up)
    feet = assign_feet(rec, grf, method=point_rate_method, cutoff_hz=cutoff_hz,
                       threshold_n=threshold_n)
    ground: dict[str, _Load] = {}
    for side in sides:
        load = feet[side]
        stance = load.in_stance[:, None]
        ground[side] = _Load(force_n=np.where(stance, np.nan_to_num(load.force_n), 0.0),
                             cop_m=np.where(stance, load.cop_m, np.nan),
                             free_moment_nm=np.where(stance, np.nan_to_num(load.free_moment_nm),
                                                     0.0))
    toe = {s: markers[SIDE_PREFIX[s] + 'TOE'] for s in sides}
    joints = inverse_dynamics(limb, toe, ground, float(mass), rec.rate_hz, rec.time_s, up)
    valid: dict[str, np.ndarray] = {}
    edge = np.zeros(rec.n_frames, dtype=bool)
    edge[EDGE_FRAMES:rec.n_frames - EDGE_FRAMES] = True
    gait = list(rec.events) if rec.events else _detected_events(rec)
    for side in sides:
        ok = ~feet[side].excluded & edge & ~unmeasured_stance(gait, side, rec.time_s,
                                                              feet[side].in_stance)
        ok &= np.all(np.isfinite(joints.moment_nm_per_kg[side]['hip']), axis=1)
        ok &= np.all(np.isfinite(joints.moment_nm_per_kg[side]['ankle']), axis=1)
        valid[side] = ok
        for table in (joints.moment_nm_per_kg[side], joints.force_n[side]):
            for joint in JOINTS:
                table[joint] = np.where(ok[:, None], table[joint], np.nan)
        for joint in JOINTS:
            joints.power_w_per_kg[side][joint] = np.where(ok, joints.power_w_per_kg[side][joint],
                                                          np.nan)
        for table_w in (joints.ankle_wrench_shank, joints.ground_wrench_ankle):
            f, m = table_w[side]
            table_w[side] = (np.where(ok[:, None], f, np.nan), np.where(ok[:, None], m, np.nan))
    return RecordingKinetics(joints=joints, feet=feet, valid=valid, lab_axes=axes)


def _detected_events(rec: Recording) -> list[GaitEvent]:
    from knee_mocap.events import detect_events

    try:
        return detect_events(rec)
    except ValueError:
        return []


def unmeasured_stance(events: list[GaitEvent], side: str, time_s: np.ndarray,
                      in_stance: np.ndarray, tolerance_frames: int = 3) -> np.ndarray:
    """Frames where the gait events put ``side`` in stance but no plate measured the foot.

    Stance runs from a heel strike to the next toe off of that side (from the start of the
    data to a first toe off), less ``tolerance_frames`` at each end (at heel strike and toe off
    the load is near zero, and the file's events and the force threshold differ by a frame or
    two); a frame within ``tolerance_frames`` of a measured contact counts as measured.  In the
    frames returned the ground load is unknown, so the joint loads are too.
    """
    n = time_s.size
    stance = np.zeros(n, dtype=bool)
    dt = tolerance_frames * (float(time_s[1] - time_s[0]) if n > 1 else 0.0)
    ev = sorted((e.t, e.event) for e in events if e.side == side)
    start: float | None = float(time_s[0]) - dt if ev and ev[0][1] == 'toe_off' else None
    for t, kind in ev:
        if kind == 'heel_strike':
            start = t
        elif start is not None:
            stance |= (time_s > start + dt) & (time_s < t - dt)
            start = None
    if start is not None:
        stance |= time_s > start + dt
    measured = np.convolve(in_stance.astype(float), np.ones(2 * tolerance_frames + 1),
                           mode='same') > 0
    return stance & ~measured


@dataclass
class _Load:
    force_n: np.ndarray
    cop_m: np.ndarray
    free_moment_nm: np.ndarray

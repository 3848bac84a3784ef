"""The exogenous inputs of the knee models: one declaration of the signals that move them.

Pure core module (no rclpy).  The models (:class:`knee_model.dynamics.KneeDynamics`,
:class:`knee_model.orthosis.OrthosisDynamics`) take, besides their state and actuator input, a
vector ``w`` of recorded signals: the femur's motion (the femur turns about the hip by the thigh
inclination, and the hip centre accelerates in the lab's sagittal plane) and the load the foot
puts on the shank at the ankle centre, in the shank's frame (the ground reaction through the
foot's inverse dynamics; docs/model.md "Ground loads and hip motion").
:data:`SIGNALS` declares them once, in order, each with its unit in its name; the models' casadi
symbol (:func:`symbol`), the plant's input (:class:`knee_model.plant.Plant` ``set_inputs``),
the MPC's preview (``knee_orthosis_ctrl.reference``), the model and controller
nodes and the fitting study all build ``w`` from here, so that a new signal is declared in one
place:

* :data:`NAMES` / :data:`NW` / :data:`INDEX`: the order and size of ``w``;
* :func:`vector` (one sample from a mapping name -> value; a missing, unknown or non-finite
  signal is a :class:`InputError` naming it), :func:`matrix` (samples over time, ``(n, NW)``),
  :func:`as_dict`, :func:`zeros` (the model at rest: a still, vertical femur, nothing at the
  ankle), :func:`at_rest`
  (a sample with its rates and accelerations zeroed: what a static equilibrium holds);
* :func:`named`: read ``w`` by name, ``named(w)['thigh_acc_rad_s2']``, for a casadi symbol or a
  numpy vector alike (the dynamics read their inputs this way);
* :func:`recorded`: the signals of one side of a recording (``knee_mocap.angles.KneeAngles`` and,
  for the foot's load, ``knee_mocap.kinetics.RecordingKinetics``), with the frames where they are
  defined (:class:`RecordedInputs`).

Frames.  Lab sagittal plane (the thigh angle, the hip acceleration): x forward (the direction of
walking, horizontal), y up, z the subject's right (``knee_mocap.angles.lab_axes``).  Shank frame
(the foot's load): the tibia's own axes, x anterior, y proximal (ankle to knee), z its flexion
axis, to the right, as the model's tibia frame; the load is taken there, not in the lab, because
the planar knee lives in the plane of its flexion axis, which in walking is turned up to ~30 deg
from the lab's z (toe-out, hip rotation; docs/model.md).  Moments are about +z: + turns the toes
up (extends the knee when applied to the shank).  A signal that is not :attr:`Signal.required`
(the hip acceleration and the foot's load: a source may have no hip centre or no force plate) may
be left out of a mapping given to :func:`vector` / :func:`matrix`; it is then 0 (a still hip,
nothing at the ankle).  The thigh signals are required.

The foot's load on the shank includes the foot's own weight and inertia (the foot's inverse
dynamics), so a model given it must not carry a foot of its own
(:func:`knee_model.dynamics.without_foot`); with the load at 0 the models keep the foot rigid to
the shank (swing without a recording's kinetics).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike
from scipy import signal


@dataclass(frozen=True)
class Signal:
    """One exogenous input: its unit-named name, SI unit and meaning.

    ``held_at_rest``: the signal is a pose or a load that a static equilibrium keeps
    (:func:`at_rest`); otherwise it is a rate or an acceleration, zero at rest.  ``required``:
    a mapping of signals must give it; otherwise it may be left out and is then 0."""

    name: str
    unit: str
    description: str
    held_at_rest: bool
    required: bool = True


#: the exogenous inputs, in the order of ``w``.
SIGNALS: tuple[Signal, ...] = (
    Signal('thigh_angle_rad', 'rad', 'thigh inclination: the femur long axis from the vertical, '
           '+ forward (the femur frame turned by it about +z, about the hip)', True),
    Signal('thigh_rate_rad_s', 'rad/s', 'rate of the thigh inclination', False),
    Signal('thigh_acc_rad_s2', 'rad/s^2', 'acceleration of the thigh inclination', False),
    Signal('hip_acc_x_m_s2', 'm/s^2', 'acceleration of the hip centre, lab sagittal x (forward)',
           False, required=False),
    Signal('hip_acc_y_m_s2', 'm/s^2', 'acceleration of the hip centre, lab sagittal y (up)',
           False, required=False),
    Signal('ankle_force_anterior_n', 'N', "the foot's load on the shank at the ankle centre: the "
           "force along the shank frame's x (anterior, normal to the tibia axis)", True,
           required=False),
    Signal('ankle_force_proximal_n', 'N', "the foot's load on the shank: the force along the "
           "shank frame's y (the tibia axis, ankle to knee; + pushes the shank up)", True,
           required=False),
    Signal('ankle_moment_nm', 'N*m', "the foot's load on the shank: the moment about the ankle "
           'centre, about the flexion axis +z (the right; + turns the toes up)', True,
           required=False),
    Signal('intended_knee_flexion_rad', 'rad', "the knee flexion the patient's own muscles aim "
           'for (assist mode: the recorded knee angle; their set-point is the quadriceps length '
           'there)', True, required=False),
    Signal('intended_knee_flexion_rate_rad_s', 'rad/s', 'the rate of the intended knee flexion '
           "(the recorded knee's; the muscles' damping acts on the error's rate)", False,
           required=False),
)
#: the names of :data:`SIGNALS`, in the order of ``w``.
NAMES: tuple[str, ...] = tuple(s.name for s in SIGNALS)
#: the size of ``w``.
NW: int = len(SIGNALS)
#: name -> position in ``w``.
INDEX: Mapping[str, int] = MappingProxyType({n: i for i, n in enumerate(NAMES)})

_BY_NAME: Mapping[str, Signal] = MappingProxyType({s.name: s for s in SIGNALS})


class InputError(ValueError):
    """An exogenous input is missing, unknown, of the wrong size or not finite."""


def index(name: str) -> int:
    """The position of the signal ``name`` in ``w``."""
    try:
        return INDEX[name]
    except KeyError:
        raise InputError(f"unknown exogenous input '{name}' (declared: {', '.join(NAMES)})") from None


class Named:
    """``w`` read by name: ``named(w)['thigh_acc_rad_s2']`` is ``w[INDEX['thigh_acc_rad_s2']]``
    (a casadi symbol's element or a float), so the models never index ``w`` by position."""

    __slots__ = ('_w',)

    def __init__(self, w: Any) -> None:
        self._w = w

    def __getitem__(self, name: str) -> Any:
        return self._w[index(name)]


def named(w: Any) -> Named:
    """``w`` (casadi symbol or expression, or a numpy vector) read by signal name."""
    return Named(w)


def symbol(name: str = 'w') -> ca.SX:
    """The casadi symbol of ``w`` (``NW`` x 1)."""
    return ca.SX.sym(name, NW)


def zeros() -> np.ndarray:
    """``w`` of the model at rest: a still, vertical femur (standing), nothing at the ankle."""
    return np.zeros(NW)


def check(w: ArrayLike, source: str = 'exogenous inputs') -> np.ndarray:
    """``w`` as a float vector of the declared size, every signal finite; else an
    :class:`InputError` naming the signal (and ``source``)."""
    arr = np.asarray(w, dtype=float).reshape(-1)
    if arr.size != NW:
        raise InputError(f'{source}: {arr.size} values, the exogenous inputs are {NW} '
                         f'({", ".join(NAMES)})')
    for name, v in zip(NAMES, arr):
        if not math.isfinite(v):
            raise InputError(f'{source}: {name} is not finite ({v})')
    return arr


def _check_names(names: Mapping[str, Any], source: str) -> None:
    """Every required signal and nothing undeclared, or an :class:`InputError` naming the first
    that is unknown or missing."""
    unknown = [k for k in names if k not in INDEX]
    if unknown:
        raise InputError(f"{source}: unknown exogenous input '{unknown[0]}' "
                         f"(declared: {', '.join(NAMES)})")
    missing = [s.name for s in SIGNALS if s.required and s.name not in names]
    if missing:
        raise InputError(f"{source}: exogenous input '{missing[0]}' missing "
                         f"(declared: {', '.join(NAMES)})")


def vector(values: Mapping[str, float], source: str = 'exogenous inputs') -> np.ndarray:
    """One sample of ``w`` from a mapping signal name -> value (SI, the unit in the name).  Every
    required signal must be there, every value finite, and nothing undeclared: a missing,
    unknown or non-finite signal is an :class:`InputError` naming it; an optional signal left
    out is 0."""
    _check_names(values, source)
    out = np.zeros(NW)
    for i, name in enumerate(NAMES):
        if name not in values:
            continue
        try:
            v = float(values[name])
        except (TypeError, ValueError):
            raise InputError(f'{source}: {name} is not a number ({values[name]!r})') from None
        if not math.isfinite(v):
            raise InputError(f'{source}: {name} is not finite ({v})')
        out[i] = v
    return out


def matrix(columns: Mapping[str, ArrayLike], source: str = 'exogenous inputs') -> np.ndarray:
    """Samples of ``w`` over time, ``(n, NW)``, from a mapping signal name -> array of ``n``
    values.  Every required signal must be there and nothing undeclared (:class:`InputError`;
    an optional signal left out is 0); the values are not checked for finiteness (a recording
    may have gaps; its reader fills them)."""
    _check_names(columns, source)
    given = {n: np.asarray(columns[n], dtype=float).reshape(-1) for n in NAMES if n in columns}
    if len({c.size for c in given.values()}) > 1:
        sizes = ', '.join(f'{n} {c.size}' for n, c in given.items())
        raise InputError(f'{source}: the exogenous inputs differ in length ({sizes})')
    n = next(iter(given.values())).size
    return np.column_stack([given.get(name, np.zeros(n)) for name in NAMES])


def as_dict(w: ArrayLike) -> dict[str, float]:
    """One sample of ``w`` as a mapping signal name -> value."""
    arr = np.asarray(w, dtype=float).reshape(-1)
    if arr.size != NW:
        raise InputError(f'exogenous inputs: {arr.size} values, expected {NW} ({", ".join(NAMES)})')
    return {n: float(v) for n, v in zip(NAMES, arr)}


def at_rest(w: ArrayLike | None = None) -> np.ndarray:
    """``w`` with every signal that is not :attr:`Signal.held_at_rest` (rates, accelerations)
    set to 0: the inputs of a static equilibrium in the pose (and under the loads) of ``w``;
    ``None``: :func:`zeros`."""
    if w is None:
        return zeros()
    arr = np.asarray(w, dtype=float).reshape(-1)
    if arr.size != NW:
        raise InputError(f'exogenous inputs: {arr.size} values, expected {NW} ({", ".join(NAMES)})')
    return np.array([v if s.held_at_rest else 0.0 for s, v in zip(SIGNALS, arr)])


#: the signals of the femur's turning about the hip: what the thigh stream alone gives
#: (``knee_model.plant.ThighInput``, the graph's model node today).
THIGH_SIGNALS: tuple[str, str, str] = ('thigh_angle_rad', 'thigh_rate_rad_s', 'thigh_acc_rad_s2')
#: the signals :func:`recorded` takes from the hip centre and from the foot's load (kinetics).
HIP_SIGNALS: tuple[str, str] = ('hip_acc_x_m_s2', 'hip_acc_y_m_s2')
ANKLE_SIGNALS: tuple[str, str, str] = ('ankle_force_anterior_n', 'ankle_force_proximal_n',
                                       'ankle_moment_nm')
#: the signal of the patient's intent (assist mode): the knee angle the recording's frame gives
#: beside the thigh (``<side>_knee_flexion`` of the same JointState in the graph).
INTENT_SIGNALS: tuple[str, str] = ('intended_knee_flexion_rad', 'intended_knee_flexion_rate_rad_s')


@dataclass(frozen=True)
class RecordedInputs(Mapping[str, np.ndarray]):
    """The exogenous inputs of one side of a recording: a mapping signal name -> array over the
    frames (every declared signal), with where they hold.

    ``valid`` (n,): frames whose every signal is measured (thigh and hip defined; the foot's
    load known: the foot on a plate, or off the ground).  Elsewhere the hip acceleration and the
    foot's load are 0, never NaN (a stance off the plates, a foot partly off a plate, the
    kinetics' edge frames), so no NaN reaches a model; the thigh signals are as recorded (NaN in
    marker gaps, as before: the reference fills them over ``valid``).  ``load_measured`` (n,):
    frames whose foot load is known (the foot on a plate, or in swing).  ``notes``: one sentence
    per signal group that is missing or partly missing."""

    signals: Mapping[str, np.ndarray]
    valid: np.ndarray
    load_measured: np.ndarray
    notes: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def __iter__(self) -> Any:
        return iter(self.signals)

    def __len__(self) -> int:
        return len(self.signals)


def second_derivative(x: ArrayLike, rate_hz: float, cutoff_hz: float | None = None) -> np.ndarray:
    """d2x/dt2 along axis 0 of a signal sampled at ``rate_hz``: central differences applied
    twice (``numpy.gradient``, 2nd-order edges: how knee_mocap differentiates, so the plant's
    base acceleration and the inverse dynamics' segment accelerations agree), after an optional
    zero-phase Butterworth low-pass (4th order, ``scipy.signal.sosfiltfilt``).  Gaps (NaN) are
    bridged linearly first; at least 3 finite samples are needed, else zeros."""
    arr = np.asarray(x, dtype=float)
    flat = arr.reshape(arr.shape[0], -1).copy()
    t = np.arange(arr.shape[0], dtype=float)
    for j in range(flat.shape[1]):
        ok = np.isfinite(flat[:, j])
        if ok.sum() < 3:
            flat[:, j] = 0.0
            continue
        flat[:, j] = np.interp(t, t[ok], flat[ok, j])
    if arr.shape[0] < 3:
        return np.zeros_like(arr)
    if cutoff_hz is not None:
        sos = signal.butter(4, cutoff_hz, btype='lowpass', fs=rate_hz, output='sos')
        flat = signal.sosfiltfilt(sos, flat, axis=0)
    h = 1.0 / float(rate_hz)
    acc = np.gradient(np.gradient(flat, h, axis=0, edge_order=2), h, axis=0, edge_order=2)
    return acc.reshape(arr.shape)


def ankle_load_shank(kinetics: Any, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The load the foot of ``side`` puts on the shank at the ankle centre, in the shank frame:
    ``(n, 3)`` columns force anterior, force proximal (N), moment about the flexion axis to the
    right (N*m), NaN where the kinetics are not valid; and where they are (n,).

    ``kinetics``: ``knee_mocap.kinetics.RecordingKinetics`` (duck-typed): its
    ``joints.ankle_wrench_shank[side]``, the foot's inverse dynamics (the ground reaction, the
    foot's weight and inertia) in the tibia frame of Plug-in Gait (x anterior, y left, z
    proximal): anterior = x, proximal = z, moment = -(moment . y).  The force along the flexion
    axis and the moments about x and z are left out (the plant is planar)."""
    force, moment = kinetics.joints.ankle_wrench_shank[side]
    force, moment = np.asarray(force, dtype=float), np.asarray(moment, dtype=float)
    ok = np.asarray(kinetics.valid[side], dtype=bool)
    out = np.column_stack([force[:, 0], force[:, 2], -moment[:, 1]])
    ok = ok & np.all(np.isfinite(out), axis=1)
    return np.where(ok[:, None], out, np.nan), ok


def recorded(angles: Any, side: str, kinetics: Any | None = None, hip_motion: bool = True,
             hip_cutoff_hz: float | None = None) -> RecordedInputs:
    """All exogenous inputs of one side of a recording over its frames (:class:`RecordedInputs`,
    a mapping signal name -> array).

    ``angles``: ``knee_mocap.angles.KneeAngles`` (duck-typed: knee_model does not depend on
    knee_mocap): the thigh inclination, its rate and acceleration of ``side``, and the hip centre
    in the lab sagittal plane (``hip_sagittal_m``), differentiated twice
    (:func:`second_derivative`; ``hip_cutoff_hz``: an extra low-pass, default none, as the
    inverse dynamics on Nexus-filtered trajectories).  ``kinetics``:
    ``knee_mocap.kinetics.RecordingKinetics`` of the same recording (or None): the foot's load on
    the shank (:func:`ankle_load_shank`).  Without kinetics, or for a side it does not hold, the
    load is 0 and a note says so; frames where the kinetics are not valid (a stance off the
    plates, ...) get 0 and are not :attr:`RecordedInputs.valid`.  ``hip_motion=False``: the
    hip acceleration is left at 0 (a hip fixed in the lab, what the femur-only stream gives)."""
    sides = getattr(angles, 'sides', ())
    if side not in sides:
        raise InputError(f'exogenous inputs: side {side!r} not in the recording (found '
                         f'{", ".join(sides) or "none"})')
    thigh = np.asarray(angles.thigh_inclination_rad[side], dtype=float)
    n = thigh.size
    signals: dict[str, np.ndarray] = {
        'thigh_angle_rad': thigh,
        'thigh_rate_rad_s': np.asarray(angles.thigh_rate_rad_s[side], dtype=float),
        'thigh_acc_rad_s2': np.asarray(angles.thigh_acc_rad_s2[side], dtype=float),
    }
    valid_side = getattr(angles, 'valid_side', {}).get(side)
    valid = np.isfinite(thigh) if valid_side is None else np.asarray(valid_side, dtype=bool).copy()
    notes: list[str] = []
    hip = getattr(angles, 'hip_sagittal_m', {}).get(side) if hip_motion else None
    if not hip_motion:
        hip_acc = np.zeros((n, 2))
    elif hip is None:
        notes.append(f'{side}: no hip centre in the recording: hip acceleration 0 (hip fixed)')
        hip_acc = np.zeros((n, 2))
    else:
        hip = np.asarray(hip, dtype=float)
        hip_ok = np.all(np.isfinite(hip), axis=1)
        hip_acc = np.where(hip_ok[:, None],
                           second_derivative(hip, float(angles.rate_hz), hip_cutoff_hz), 0.0)
        valid &= hip_ok
    signals.update(zip(HIP_SIGNALS, hip_acc.T))
    load = np.zeros((n, 3))
    measured = np.zeros(n, dtype=bool)
    if kinetics is None:
        notes.append(f"{side}: no kinetics given: the foot's load on the shank 0")
    elif side not in getattr(kinetics.joints, 'sides', ()):
        notes.append(f"{side}: no kinetics for this side: the foot's load on the shank 0")
    else:
        raw, measured = ankle_load_shank(kinetics, side)
        load = np.where(measured[:, None], raw, 0.0)
        if not measured.all():
            notes.append(f"{side}: the foot's load on the shank unknown in "
                         f'{int((~measured).sum())} of {n} frames (stance off the plates, excluded '
                         'contact or edge frames): 0 there, frames marked not valid')
    if kinetics is not None:
        valid &= measured           # the load is unknown where it was not measured
    signals.update(zip(ANKLE_SIGNALS, load.T))
    for name, attr in zip(INTENT_SIGNALS, ('flexion_rad', 'flexion_rate_rad_s')):
        values = getattr(angles, attr, {}).get(side)
        signals[name] = np.zeros(n) if values is None else np.asarray(values, dtype=float)
    return RecordedInputs(signals={name: signals[name] for name in NAMES}, valid=valid,
                          load_measured=measured, notes=tuple(notes))


def thigh(angle_rad: float, rate_rad_s: float = 0.0, acc_rad_s2: float = 0.0) -> np.ndarray:
    """``w`` of the femur turning about a still hip with nothing at the ankle: the thigh angle,
    rate and acceleration, every other signal 0 (the seated test: ``thigh(pi / 2)``)."""
    return vector({'thigh_angle_rad': angle_rad, 'thigh_rate_rad_s': rate_rad_s,
                   'thigh_acc_rad_s2': acc_rad_s2}, 'thigh inputs')

"""The exogenous inputs of the knee models: one declaration of the signals that move them.

Pure core module (no rclpy).  The models (:class:`knee_model.dynamics.KneeDynamics`,
:class:`knee_model.orthosis.OrthosisDynamics`) take, besides their state and actuator input, a
vector ``w`` of recorded signals: today the femur's motion (the femur turns about the hip, fixed
in the lab).  :data:`SIGNALS` declares them once, in order, each with its unit in its name; the
models' casadi symbol (:func:`symbol`), the plant's input (:class:`knee_model.plant.Plant`
``set_inputs``), the MPC's preview (``knee_orthosis_ctrl.reference``), the model and controller
nodes and the fitting study all build ``w`` from here, so that a new signal is declared in one
place:

* :data:`NAMES` / :data:`NW` / :data:`INDEX`: the order and size of ``w``;
* :func:`vector` (one sample from a mapping name -> value; a missing, unknown or non-finite
  signal is a :class:`InputError` naming it), :func:`matrix` (samples over time, ``(n, NW)``),
  :func:`as_dict`, :func:`zeros` (the model at rest: a still, vertical femur), :func:`at_rest`
  (a sample with its rates and accelerations zeroed: what a static equilibrium holds);
* :func:`named`: read ``w`` by name, ``named(w)['thigh_acc_rad_s2']``, for a casadi symbol or a
  numpy vector alike (the dynamics read their inputs this way);
* :func:`recorded`: the signals of one side of a recording (``knee_mocap.angles.KneeAngles``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class Signal:
    """One exogenous input: its unit-named name, SI unit and meaning.

    ``held_at_rest``: the signal is a pose or a load that a static equilibrium keeps
    (:func:`at_rest`); otherwise it is a rate or an acceleration, zero at rest."""

    name: str
    unit: str
    description: str
    held_at_rest: bool


#: the exogenous inputs, in the order of ``w``.
SIGNALS: tuple[Signal, ...] = (
    Signal('thigh_angle_rad', 'rad', 'thigh inclination: the femur long axis from the vertical, '
           '+ forward (the femur frame turned by it about +z, about the hip)', True),
    Signal('thigh_rate_rad_s', 'rad/s', 'rate of the thigh inclination', False),
    Signal('thigh_acc_rad_s2', 'rad/s^2', 'acceleration of the thigh inclination', False),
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
    """``w`` of the model at rest: a still, vertical femur (standing)."""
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
    """Every declared signal and nothing else, or an :class:`InputError` naming the first that
    is unknown or missing."""
    unknown = [k for k in names if k not in INDEX]
    if unknown:
        raise InputError(f"{source}: unknown exogenous input '{unknown[0]}' "
                         f"(declared: {', '.join(NAMES)})")
    missing = [n for n in NAMES if n not in names]
    if missing:
        raise InputError(f"{source}: exogenous input '{missing[0]}' missing "
                         f"(declared: {', '.join(NAMES)})")


def vector(values: Mapping[str, float], source: str = 'exogenous inputs') -> np.ndarray:
    """One sample of ``w`` from a mapping signal name -> value (SI, the unit in the name).  Every
    declared signal must be there and finite, and nothing else: a missing, unknown or
    non-finite signal is an :class:`InputError` naming it."""
    _check_names(values, source)
    out = np.empty(NW)
    for i, name in enumerate(NAMES):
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
    values.  Every declared signal must be there and nothing else (:class:`InputError`); the
    values are not checked for finiteness (a recording may have gaps; its reader fills them)."""
    _check_names(columns, source)
    cols = [np.asarray(columns[n], dtype=float).reshape(-1) for n in NAMES]
    if len({c.size for c in cols}) > 1:
        sizes = ', '.join(f'{n} {c.size}' for n, c in zip(NAMES, cols))
        raise InputError(f'{source}: the exogenous inputs differ in length ({sizes})')
    return np.column_stack(cols)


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


def recorded(angles: Any, side: str) -> dict[str, np.ndarray]:
    """The exogenous inputs of one side of a recording over its frames: signal name -> array.

    ``angles``: ``knee_mocap.angles.KneeAngles`` (duck-typed: knee_model does not depend on
    knee_mocap): the thigh inclination, its rate and acceleration of ``side``."""
    sides = getattr(angles, 'sides', ())
    if side not in sides:
        raise InputError(f'exogenous inputs: side {side!r} not in the recording (found '
                         f'{", ".join(sides) or "none"})')
    return {
        'thigh_angle_rad': np.asarray(angles.thigh_inclination_rad[side], dtype=float),
        'thigh_rate_rad_s': np.asarray(angles.thigh_rate_rad_s[side], dtype=float),
        'thigh_acc_rad_s2': np.asarray(angles.thigh_acc_rad_s2[side], dtype=float),
    }

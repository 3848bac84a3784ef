"""Reference handling: what the MPC is asked to track over its horizon.

Two sources, one output type (:class:`ReferenceWindow`):

* :class:`RecordedReference` - the recording is known in advance (offline closed loop, replay of a
  file): the window is a true *preview* of the future reference, interpolated at ``t + k*dt``.
  Before the first sample and after the last one it holds the end values.
* :class:`LiveReference` - samples arrive one at a time (the node): the window *holds the last*
  accepted sample over the whole horizon.  Non-finite samples and samples older than the newest
  accepted one (reordered messages) are rejected and counted.

Both apply the range-of-motion limits (:class:`RomLimits`, e.g. a clinician's 0-90 deg) to the
flexion reference before the MPC sees it; the rate reference is zero where the limit clips.

The exogenous inputs of the model, ``w`` (the signals declared in ``knee_model.inputs``: the
femur's turning, the hip's acceleration, the foot's load at the ankle), travel with the
reference, because they come from the same recording: :attr:`ReferenceWindow.w` is the MPC's
preview of them.  Which of them a recorded reference carries is decided once, when it is built
(:meth:`RecordedReference.from_knee_angles`: the femur's turning only by default, the signals the
graph's model node gets; with ``stance=True`` the hip's motion and the foot's load too), and the
closed loop feeds its plant from the same reference (:attr:`RecordedReference.thigh_only`,
``knee_orthosis_ctrl.closed_loop.ClosedLoop``), so the plant's ``w`` and the preview never
differ in what they hold.  No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from knee_model import inputs

#: number of exogenous inputs: the size of knee_model's ``w`` (``knee_model.inputs.NW``).
NW = inputs.NW
#: largest plausible thigh angular acceleration (rad/s^2) when it is estimated from live
#: velocity samples; larger differences are noise or jumps and are clipped.
MAX_LIVE_THIGH_ACC_RAD_S2 = 200.0


@dataclass(frozen=True)
class RomLimits:
    """Allowed knee flexion range (rad), applied to the reference."""

    min_rad: float
    max_rad: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_rad) and math.isfinite(self.max_rad)):
            raise ValueError(f'range of motion: limits must be finite ({self.min_rad}, '
                             f'{self.max_rad})')
        if not self.min_rad < self.max_rad:
            raise ValueError(f'range of motion: min_rad ({self.min_rad}) must be below max_rad '
                             f'({self.max_rad})')

    def clamp(self, q: ArrayLike) -> NDArray[np.float64]:
        """``q`` clipped to the range."""
        return np.clip(np.asarray(q, dtype=float), self.min_rad, self.max_rad)


@dataclass(frozen=True)
class ReferenceWindow:
    """Reference over the horizon at ``t_s[k] = t + k*dt``, ``k = 0..N``."""

    t_s: NDArray[np.float64]
    flexion_rad: NDArray[np.float64]
    flexion_rate_rad_s: NDArray[np.float64]
    w: NDArray[np.float64]          # (N+1, NW): the exogenous inputs, columns knee_model.inputs.NAMES

    @property
    def steps(self) -> int:
        """Horizon length N."""
        return len(self.t_s) - 1


def _fill_invalid(time_s: NDArray[np.float64], values: NDArray[np.float64],
                  valid: NDArray[np.bool_], name: str) -> NDArray[np.float64]:
    ok = valid & np.isfinite(values)
    if not ok.any():
        raise ValueError(f'reference: {name} has no valid sample')
    if ok.all():
        return values
    return np.interp(time_s, time_s[ok], values[ok])


class _Interpolant:
    """Linear interpolation of sampled signals at the query times ``x`` (``numpy.interp``'s
    rule and arithmetic, so its values to the last bit: the end samples held outside ``xp``),
    with the search for ``x`` among ``xp`` done once for every signal of a window (the
    controller's preview interpolates 2 + NW signals each step, over recordings up to an
    hour long)."""

    def __init__(self, xp: NDArray[np.float64], x: NDArray[np.float64]) -> None:
        n = len(xp)
        self.below, self.above = x < xp[0], x >= xp[-1]
        j = np.clip(np.searchsorted(xp, x, side='right') - 1, 0, n - 2)
        self.j = j
        self.dx = x - xp[j]
        self.span = xp[j + 1] - xp[j]

    def __call__(self, fp: NDArray[np.float64]) -> NDArray[np.float64]:
        """``fp`` (samples, or samples x signals) at the query times."""
        j = self.j
        lo, hi = fp[j], fp[j + 1]
        shape = (-1,) + (1,) * (fp.ndim - 1)
        out = (hi - lo) / self.span.reshape(shape) * self.dx.reshape(shape) + lo
        out[self.below] = fp[0]
        out[self.above] = fp[-1]
        return out


class RecordedReference:
    """Preview reference from a whole recording (see the module docstring).

    The exogenous inputs over the samples are given by name (``knee_model.inputs.NAMES``), as
    ``signals`` (a mapping) and/or keyword arguments (``thigh_angle_rad=...``); a signal not
    given is at rest (0: a still, vertical femur); an undeclared name is an error.
    :attr:`carried`: the names of the signals given; :attr:`thigh_only`: whether they are the
    femur's turning alone.
    """

    def __init__(self, time_s: ArrayLike, flexion_rad: ArrayLike, rom: RomLimits,
                 signals: Mapping[str, ArrayLike] | None = None,
                 valid: ArrayLike | None = None, **named: ArrayLike) -> None:
        given = dict(signals or {}, **named)
        for name in given:
            inputs.index(name)              # an undeclared signal: InputError naming it
        #: the signals given (carried from the source; the others are 0), in the declared order
        self.carried: tuple[str, ...] = tuple(n for n in inputs.NAMES if n in given)
        t = np.asarray(time_s, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise ValueError('reference: time_s must be a 1-D array of at least 2 samples')
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
            raise ValueError('reference: time_s must be finite and strictly increasing')
        ok = np.ones(len(t), bool) if valid is None else np.asarray(valid, dtype=bool)
        if ok.shape != t.shape:
            raise ValueError('reference: valid must have the shape of time_s')

        def column(values: ArrayLike | None, name: str) -> NDArray[np.float64]:
            if values is None:
                return np.zeros_like(t)
            arr = np.asarray(values, dtype=float)
            if arr.shape != t.shape:
                raise ValueError(f'reference: {name} has {arr.shape} samples, time_s {t.shape}')
            return _fill_invalid(t, arr, ok, name)

        self.rom = rom
        self.time_s = t
        self.raw_flexion_rad = column(flexion_rad, 'flexion_rad')
        self.flexion_rad = rom.clamp(self.raw_flexion_rad)
        self.flexion_rate_rad_s = np.gradient(self.flexion_rad, t)
        #: passes of the recording back to back (a repeated replay): the preview wraps around
        #: one period = first to one sample after the last sample (the mocap node's loop period)
        self.repeat = 1
        self.period_s = float(t[-1] - t[0] + np.median(np.diff(t)))
        #: the exogenous inputs at the samples, (n, NW), columns ``knee_model.inputs.NAMES``
        self.w = np.column_stack([column(given.get(name), name) for name in inputs.NAMES])
        #: what the source said about the signals it could not give (from_knee_angles)
        self.notes: tuple[str, ...] = ()
        #: stance references (from_knee_angles): the hip centre velocity the mocap node
        #: publishes, (n, 2) m/s, and where the foot's load is known (an ankle wrench published)
        self.hip_velocity_m_s: NDArray[np.float64] | None = None
        self.load_measured: NDArray[np.bool_] | None = None
        #: the recording's inverse-dynamics knee moment at the samples (N.m/kg of the recorded
        #: subject, extensor +; NaN where undefined), for the run's knee moment agreement; None
        #: without kinetics.  Not an input of the model.
        self.inverse_dynamics_knee_moment_nm_per_kg: NDArray[np.float64] | None = None

    @classmethod
    def from_knee_angles(cls, angles: Any, side: str, rom: RomLimits, kinetics: Any | None = None,
                         stance: bool = False, intent: bool = False) -> 'RecordedReference':
        """From ``knee_mocap.angles.KneeAngles`` for ``side`` ('left'/'right').

        By default the reference carries the femur's turning only
        (``knee_model.inputs.THIGH_SIGNALS``): what the graph's model node gets from the thigh
        stream, so the MPC previews what the plant is given.  ``stance=True``: also the hip
        centre's acceleration (the plant input's rule, ``knee_model.plant.HipInput``: the
        backward difference of the hip velocity the mocap node publishes) and the foot's load on
        the shank at the ankle (the ground reaction through the foot's inverse dynamics:
        ``knee_model.inputs.recorded`` with ``kinetics``, a
        ``knee_mocap.kinetics.RecordingKinetics`` of the same recording; without it the load is
        0), for a plant fed what the mocap node publishes for each frame (:meth:`stance_frame`,
        :attr:`thigh_only` False) whose knee has no foot of its own
        (``knee_model.dynamics.without_foot``).

        ``intent=True`` (assist mode): the reference also carries the patient's intended knee
        angle, the recorded one (``knee_model.inputs.INTENT_SIGNALS``), which the patient's own
        muscles follow in the plant and the preview.

        ``angles`` and ``kinetics`` are duck-typed (``Any``): this package does not depend on
        knee_mocap.
        """
        sides = getattr(angles, 'sides', ())
        if side not in sides:
            raise ValueError(f'reference: side {side!r} not in the recording (found '
                             f'{", ".join(sides) or "none"})')
        if kinetics is not None and not stance:
            raise ValueError("reference: kinetics given without stance=True (the foot's load "
                             'would reach neither the preview nor the plant)')
        rec = inputs.recorded(angles, side, kinetics if stance else None, hip_motion=stance)
        carried = ([n for n in inputs.NAMES if n not in inputs.INTENT_SIGNALS] if stance
                   else list(inputs.THIGH_SIGNALS))
        carried += list(inputs.INTENT_SIGNALS) if intent else []
        signals = {n: rec[n] for n in carried}
        hip_velocity = getattr(angles, 'hip_sagittal_m_s', {}).get(side) if stance else None
        if hip_velocity is not None:
            # the hip acceleration by the one rule of the plant's input (the backward difference
            # of the velocity the mocap node publishes, knee_model.plant.HipInput), not the
            # second difference of the position: the preview and the plant derive it alike
            from knee_model.plant import HipInput
            hip_velocity = np.asarray(hip_velocity, dtype=float)
            acc = HipInput.series(angles.time_s, hip_velocity)
            signals.update(zip(inputs.HIP_SIGNALS, acc.T))
        ref = cls(angles.time_s, angles.flexion_rad[side], rom,
                  signals=signals, valid=getattr(angles, 'valid', None))
        ref.notes = tuple(rec.notes) if stance else ()
        ref.hip_velocity_m_s = hip_velocity
        ref.load_measured = np.asarray(rec.load_measured, dtype=bool) if stance else None
        if stance and kinetics is not None:
            moment = np.asarray(kinetics.joints.moment_nm_per_kg[side]['knee'], dtype=float)
            if moment.shape[0] == ref.time_s.size:
                ref.inverse_dynamics_knee_moment_nm_per_kg = moment[:, 0].copy()
        return ref

    def stance_frame(self, i: int) -> tuple[tuple[float, float] | None, Any]:
        """What the mocap node publishes for sample ``i`` beside the thigh: the hip centre
        velocity (``<side>_hip_x`` / ``_hip_y`` rows, m/s; None without a hip centre) and the
        ankle wrench (a ``knee_model.plant.AnkleWrench``; None where the foot's load is not
        known, where the mocap node publishes none).  For a plant fed through
        ``knee_model.plant.StanceInput`` as the model node feeds it (``stance=True`` only)."""
        from knee_model.plant import AnkleWrench
        vel = None if self.hip_velocity_m_s is None else (
            float(self.hip_velocity_m_s[i, 0]), float(self.hip_velocity_m_s[i, 1]))
        ankle = None
        if self.load_measured is not None and bool(self.load_measured[i]):
            ankle = AnkleWrench.of_load(*(float(self.w[i, inputs.INDEX[n]])
                                          for n in inputs.ANKLE_SIGNALS))
        return vel, ankle

    def segment(self, start: int, stop: int, rom: RomLimits | None = None) -> 'RecordedReference':
        """Samples ``start:stop`` as a reference of their own: the same signals, notes and stance
        data (hip velocity, where the foot's load is known, the inverse-dynamics moment) over
        those samples, clamped to ``rom`` (default this reference's range of motion).  One gait
        cycle of a recording for the fitting study's closed loop."""
        sl = slice(start, stop)
        t = self.time_s[sl]
        if t.size < 2:
            raise ValueError(f'reference: segment {start}:{stop} has {t.size} samples (need 2)')
        ref = RecordedReference(t, self.raw_flexion_rad[sl], rom or self.rom,
                                signals={n: self.w[sl, inputs.INDEX[n]] for n in self.carried})
        ref.notes = self.notes

        def part(values: Any) -> Any:
            return None if values is None else np.array(values[sl])

        ref.hip_velocity_m_s = part(self.hip_velocity_m_s)
        ref.load_measured = part(self.load_measured)
        ref.inverse_dynamics_knee_moment_nm_per_kg = part(self.inverse_dynamics_knee_moment_nm_per_kg)
        return ref

    @property
    def thigh_only(self) -> bool:
        """True when the reference carries the femur's turning alone
        (``knee_model.inputs.THIGH_SIGNALS``, and in assist mode the intended knee angle the
        same JointState gives): the closed loop then feeds its plant through the
        thigh stream (``knee_model.plant.ThighInput``, as the graph's model node does); otherwise
        it gives the plant every signal of the reference's frames."""
        return set(self.carried) <= set(inputs.THIGH_SIGNALS) | set(inputs.INTENT_SIGNALS)

    @property
    def carries_intent(self) -> bool:
        """True when the reference carries the patient's intended knee angle (assist mode): the
        closed loop gives the plant the frame's recorded angle as ``intended_knee_flexion_rad``."""
        return set(inputs.INTENT_SIGNALS) <= set(self.carried)

    def frame(self, i: int) -> dict[str, float]:
        """The exogenous inputs of sample ``i`` by name (as the mocap node publishes a frame)."""
        return inputs.as_dict(self.w[i])

    @property
    def t_start(self) -> float:
        """First sample time (s)."""
        return float(self.time_s[0])

    @property
    def t_end(self) -> float:
        """Last sample time (s)."""
        return float(self.time_s[-1])

    def window(self, t: float, steps: int, dt: float) -> ReferenceWindow:
        """Preview at ``t + k*dt``, ``k = 0..steps``, holding the end values outside the record."""
        tk = t + dt * np.arange(steps + 1, dtype=np.float64)
        tq = tk
        if self.repeat > 1:                 # pass k of a repeated replay: the same recording
            t0 = self.time_s[0]
            inside = (tk >= t0) & (tk < t0 + self.repeat * self.period_s)
            tq = np.where(inside, t0 + np.mod(tk - t0, self.period_s), tk)
        at = _Interpolant(self.time_s, tq)
        q = at(self.flexion_rad)
        qd = at(self.flexion_rate_rad_s)
        qd[(tq < self.time_s[0]) | (tq > self.time_s[-1])] = 0.0
        return ReferenceWindow(tk, q, qd, at(self.w))


class LiveReference:
    """Hold-last reference from streamed samples (see the module docstring)."""

    def __init__(self, rom: RomLimits, intent: bool = False) -> None:
        self.rom = rom
        #: assist mode: the sample's (unclipped) knee angle is the patient's intended one
        self.intent = bool(intent)
        self.last_stamp_s: float | None = None
        self._q = math.nan
        self._w = inputs.zeros()
        self.accepted = 0
        self.rejected_non_finite = 0
        self.rejected_reordered = 0

    @property
    def has_sample(self) -> bool:
        """True once a valid sample was accepted."""
        return self.last_stamp_s is not None

    def update(self, stamp_s: float, flexion_rad: float, thigh_angle_rad: float = 0.0,
               thigh_rate_rad_s: float = 0.0, flexion_rate_rad_s: float = 0.0) -> bool:
        """Offer a sample; returns False (and counts why) when it is rejected.  In assist mode
        the sample's knee angle and rate (``flexion_rate_rad_s``, 0 where not finite) are the
        patient's intended ones, as the plant is given them."""
        values = (stamp_s, flexion_rad, thigh_angle_rad, thigh_rate_rad_s)
        try:
            finite = all(math.isfinite(float(v)) for v in values)
        except (TypeError, ValueError):
            finite = False
        if not finite:
            self.rejected_non_finite += 1
            return False
        stamp_s = float(stamp_s)
        if self.last_stamp_s is not None and stamp_s <= self.last_stamp_s:
            self.rejected_reordered += 1
            return False
        acc = 0.0
        if self.last_stamp_s is not None:
            with np.errstate(over='ignore'):   # tiny stamp steps: inf, clipped below
                acc = float(np.float64(float(thigh_rate_rad_s) - inputs.named(self._w)['thigh_rate_rad_s'])
                            / np.float64(stamp_s - self.last_stamp_s))
            acc = min(max(acc, -MAX_LIVE_THIGH_ACC_RAD_S2), MAX_LIVE_THIGH_ACC_RAD_S2)
        self._q = float(self.rom.clamp(float(flexion_rad)))
        signals = {'thigh_angle_rad': float(thigh_angle_rad), 'thigh_rate_rad_s': float(thigh_rate_rad_s),
                   'thigh_acc_rad_s2': acc}
        if self.intent:   # what the plant is given for the frame, held over the horizon
            rate = float(flexion_rate_rad_s)
            signals['intended_knee_flexion_rad'] = float(flexion_rad)
            signals['intended_knee_flexion_rate_rad_s'] = rate if math.isfinite(rate) else 0.0
        self._w = inputs.vector(signals, 'live reference')
        self.last_stamp_s = stamp_s
        self.accepted += 1
        return True

    def window(self, t: float, steps: int, dt: float) -> ReferenceWindow:
        """The last accepted sample held over the horizon (zero rate reference)."""
        if not self.has_sample:
            raise ValueError('reference: no valid reference sample received yet')
        tk = t + dt * np.arange(steps + 1, dtype=np.float64)
        return ReferenceWindow(tk, np.full(steps + 1, self._q), np.zeros(steps + 1),
                               np.tile(self._w, (steps + 1, 1)))

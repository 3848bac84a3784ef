"""Safety supervisor: the last word on every command sent to the actuator.

It does not trust the MPC.  Every command leaving :meth:`Supervisor.filter` is

* finite,
* inside the actuator stroke ``[u_min_m, u_max_m]``,
* within the speed limit: ``|u_k - u_{k-1}| <= du_max_m_s * (t_k - t_{k-1})``; a time that does
  not advance (repeated, reordered or non-finite time stamps) allows no motion at all.

Faults (a non-finite or rejected MPC candidate, the caller's ``ok=False`` for a failed or
timed-out solve, or input older than ``stale_timeout_s``, or no input yet) make it **hold** the
last command for ``hold_time_s`` and then **ramp** to the safe command ``safe_u_m`` at
``ramp_rate_m_s`` (<= the speed limit).  Every change of state is recorded in
:attr:`Supervisor.events` with the time and the reason, and passed to an optional callback, so the
node can log it and the offline run can write it out ("and says so").  When the faults clear the
supervisor returns to normal operation after ``recovery_steps`` consecutive good steps (valid
inputs and a successful solve; until then it keeps holding or ramping); the rate limit makes the
hand-back bumpless.  With ``latch_faults`` (for hardware) a fault that reached the ramp to safe
is latched: the supervisor stays in ``LATCHED`` (the safe command) until :meth:`Supervisor.
clear_latch` is called (the controller node's ``~/reset_faults`` service).

Pure Python, no rclpy: the same class serves the node and the offline closed loop.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable


#: reason prefix while faults have cleared but ``recovery_steps`` good steps are still missing.
RECOVERING = 'recovering'


class SupervisorState(enum.Enum):
    """Operating state of the supervisor."""

    NORMAL = 'normal'
    HOLD = 'hold'
    RAMP_TO_SAFE = 'ramp_to_safe'
    LATCHED = 'latched'


@dataclass(frozen=True)
class SupervisorLimits:
    """Actuator limits and fault policy, SI units (commands in m)."""

    u_min_m: float
    u_max_m: float
    du_max_m_s: float
    safe_u_m: float
    ramp_rate_m_s: float
    hold_time_s: float
    stale_timeout_s: float
    recovery_steps: int
    latch_faults: bool

    def __post_init__(self) -> None:
        for name in ('u_min_m', 'u_max_m', 'du_max_m_s', 'safe_u_m', 'ramp_rate_m_s',
                     'hold_time_s', 'stale_timeout_s'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'supervisor limits: {name} must be a finite number, '
                                 f'got {value!r}')
        if not self.u_min_m < self.u_max_m:
            raise ValueError(f'supervisor limits: u_min_m ({self.u_min_m}) must be below '
                             f'u_max_m ({self.u_max_m})')
        if self.du_max_m_s <= 0.0:
            raise ValueError(f'supervisor limits: du_max_m_s must be > 0, got {self.du_max_m_s}')
        if not self.u_min_m <= self.safe_u_m <= self.u_max_m:
            raise ValueError(f'supervisor limits: safe_u_m ({self.safe_u_m}) is outside the stroke '
                             f'[{self.u_min_m}, {self.u_max_m}]')
        if not 0.0 < self.ramp_rate_m_s <= self.du_max_m_s:
            raise ValueError(f'supervisor limits: ramp_rate_m_s ({self.ramp_rate_m_s}) must be in '
                             f'(0, du_max_m_s = {self.du_max_m_s}]')
        if self.hold_time_s < 0.0 or self.stale_timeout_s <= 0.0:
            raise ValueError('supervisor limits: hold_time_s must be >= 0 and stale_timeout_s > 0')
        if isinstance(self.recovery_steps, bool) or not isinstance(self.recovery_steps, int) \
                or self.recovery_steps < 1:
            raise ValueError(f'supervisor limits: recovery_steps must be an integer >= 1, got '
                             f'{self.recovery_steps!r}')
        if not isinstance(self.latch_faults, bool):
            raise ValueError(f'supervisor limits: latch_faults must be true or false, got '
                             f'{self.latch_faults!r}')

    def clamp(self, u: float) -> float:
        """``u`` limited to the stroke."""
        return min(max(u, self.u_min_m), self.u_max_m)


@dataclass(frozen=True)
class SupervisorEvent:
    """One change of supervisor state."""

    t: float
    state: SupervisorState
    reason: str


class Supervisor:
    """Clamp, rate-limit and fault-handle the command stream (see the module docstring)."""

    def __init__(self, limits: SupervisorLimits, u0: float | None = None,
                 t0: float | None = None,
                 on_event: Callable[[SupervisorEvent], None] | None = None) -> None:
        self.limits = limits
        self.on_event = on_event
        self.events: list[SupervisorEvent] = []
        self.state = SupervisorState.NORMAL
        self.reason = ''
        self._fault_since: float | None = None
        self._good_steps = 0
        self._last_input_t: float | None = None
        start = limits.safe_u_m if u0 is None or not math.isfinite(u0) else u0
        self._u = limits.clamp(float(start))
        self._t: float | None = t0 if t0 is not None and math.isfinite(t0) else None
        self.commands = 0
        self.clamped = 0

    # -- inputs --------------------------------------------------------------------------------
    @property
    def last_command(self) -> float:
        """The last command sent (m)."""
        return self._u

    def reset(self, u: float, t: float) -> None:
        """Start from the actuator's measured position ``u`` at time ``t`` (clamped to stroke)."""
        if math.isfinite(u):
            self._u = self.limits.clamp(float(u))
        if math.isfinite(t):
            self._t = float(t)

    @property
    def latched(self) -> bool:
        """True while a latched fault holds the safe command (``latch_faults``)."""
        return self.state is SupervisorState.LATCHED

    def clear_latch(self, t: float) -> bool:
        """Release a latched fault (the operator's reset).  The supervisor then needs
        ``recovery_steps`` good steps, as after any fault, before it passes commands again.
        Returns False if nothing was latched."""
        if not self.latched:
            return False
        self._set_state(t, SupervisorState.RAMP_TO_SAFE, 'latch cleared by reset')
        self._good_steps = 0
        return True

    def note_input(self, t: float) -> None:
        """A valid reference/measurement arrived at controller time ``t``."""
        if math.isfinite(t) and (self._last_input_t is None or t > self._last_input_t):
            self._last_input_t = float(t)

    def input_age(self, t: float) -> float:
        """Seconds since the last valid input (inf if none yet)."""
        if self._last_input_t is None or not math.isfinite(t):
            return math.inf
        return t - self._last_input_t

    # -- the filter ----------------------------------------------------------------------------
    def _set_state(self, t: float, state: SupervisorState, reason: str) -> None:
        if state is self.state and reason == self.reason:
            return
        self.state = state
        self.reason = reason
        event = SupervisorEvent(t, state, reason)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def _fault_reason(self, u_candidate: float, t: float, ok: bool, reason: str) -> str:
        if not ok:
            return reason or 'controller reported failure'
        if not isinstance(u_candidate, (int, float)) or not math.isfinite(u_candidate):
            return 'non-finite command candidate'
        age = self.input_age(t)
        if age > self.limits.stale_timeout_s:
            if math.isinf(age):
                return 'no input received yet'
            return f'input stale (none for more than {self.limits.stale_timeout_s} s)'
        return ''

    def filter(self, u_candidate: float, t: float, ok: bool = True, reason: str = '') -> float:
        """The command to send at time ``t`` given the controller's candidate.

        ``ok=False`` (with ``reason``) reports a failed, rejected or timed-out solve.
        """
        lim = self.limits
        self.commands += 1
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        try:
            u_candidate = float(u_candidate)
        except (TypeError, ValueError):
            u_candidate = math.nan
        if not math.isfinite(t):
            self._set_state(self._t if self._t is not None else math.nan, SupervisorState.HOLD,
                            f'non-finite time stamp ({t!r}): holding')
            return self._u
        if self._t is None:
            self._t = t
        dt = t - self._t
        if dt <= 0.0:
            # repeated or reordered time: no time has passed, so no motion is allowed
            return self._u
        fault = self._fault_reason(u_candidate, t, ok, reason)
        if fault:
            self._good_steps = 0
        elif self._fault_since is not None or self.state is not SupervisorState.NORMAL:
            self._good_steps += 1
            if self.latched or self._good_steps < lim.recovery_steps:
                fault = (self.reason if self.latched else
                         f'{RECOVERING}: {lim.recovery_steps} consecutive good steps needed')
        if self.latched:
            target = lim.safe_u_m
            step = lim.ramp_rate_m_s * dt
        elif fault:
            if self._fault_since is None:
                self._fault_since = t
            if t - self._fault_since < lim.hold_time_s:
                self._set_state(t, SupervisorState.HOLD, fault)
                target = self._u
                step = 0.0
            else:
                latch = lim.latch_faults and not fault.startswith(RECOVERING)
                self._set_state(t, SupervisorState.LATCHED if latch
                                else SupervisorState.RAMP_TO_SAFE, fault)
                target = lim.safe_u_m
                step = lim.ramp_rate_m_s * dt
        else:
            if self._fault_since is not None or self.state is not SupervisorState.NORMAL:
                self._set_state(t, SupervisorState.NORMAL, 'recovered')
            self._fault_since = None
            target = u_candidate
            step = lim.du_max_m_s * dt
        clamped = lim.clamp(target)
        limited = min(max(clamped, self._u - step), self._u + step)
        u = lim.clamp(limited)
        if not fault and u != u_candidate:
            self.clamped += 1
        self._u = u
        self._t = t
        return u

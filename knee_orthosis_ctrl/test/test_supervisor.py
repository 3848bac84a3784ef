"""Supervisor: limits hold for every input sequence, faults hold then ramp to safe, and say so."""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from knee_orthosis_ctrl.supervisor import Supervisor, SupervisorLimits, SupervisorState

# a ball-screw-like actuator: 40 mm stroke, 50 mm/s
LIMITS = SupervisorLimits(u_min_m=0.10, u_max_m=0.14, du_max_m_s=0.05, safe_u_m=0.13,
                          ramp_rate_m_s=0.0125, hold_time_s=0.5, stale_timeout_s=0.1,
                          recovery_steps=5, latch_faults=False)
#: relative slack for float rounding in the rate check (the limit itself is exact arithmetic).
EPS = 1e-12

wild_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=0.05, max_value=0.2),                 # near and across the stroke
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0]),
)
# time increments: mostly the 10 ms period, also zero, negative (reordered), NaN and long gaps
dt_strategy = st.one_of(
    st.just(0.01), st.floats(min_value=-0.05, max_value=0.3),
    st.sampled_from([0.0, -0.01, math.nan, math.inf, 2.0]),
)
step = st.tuples(wild_float, dt_strategy, st.booleans(), st.booleans())


def check_sequence(sup: Supervisor, steps: list[tuple[float, float, bool, bool]]) -> None:
    t = 0.0
    u_prev = sup.last_command
    t_prev = 0.0
    sup.reset(u_prev, t)
    for cand, dt, ok, input_arrives in steps:
        t_new = t + dt if math.isfinite(dt) else dt
        if input_arrives:
            sup.note_input(t_new)
        u = sup.filter(cand, t_new, ok=ok)
        assert math.isfinite(u)
        assert LIMITS.u_min_m <= u <= LIMITS.u_max_m
        if math.isfinite(t_new) and t_new > t_prev:
            assert abs(u - u_prev) <= LIMITS.du_max_m_s * (t_new - t_prev) * (1 + 1e-9) + EPS
            t_prev = t_new
        else:
            assert u == u_prev          # no time passed: no motion
        u_prev = u
        if math.isfinite(t_new):
            t = t_new


@settings(max_examples=6500, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(u0=wild_float, steps=st.lists(step, min_size=1, max_size=40))
def test_every_command_finite_in_stroke_and_rate_limited(u0: float, steps: list) -> None:
    check_sequence(Supervisor(LIMITS, u0=u0), steps)


def run_until(sup: Supervisor, t_end: float, u_cand: float, t0: float, dt: float = 0.01,
              feed_input: bool = True) -> tuple[float, list[float]]:
    out = []
    t = t0
    while t < t_end - 1e-12:
        t = round(t + dt, 10)
        if feed_input:
            sup.note_input(t)
        out.append(sup.filter(u_cand, t))
    return t, out


def test_tracks_a_feasible_candidate_exactly() -> None:
    sup = Supervisor(LIMITS, u0=0.12, t0=0.0)
    sup.note_input(0.0)
    t, out = run_until(sup, 0.1, 0.1203, 0.0)
    assert out[-1] == pytest.approx(0.1203, abs=1e-15)
    assert sup.state is SupervisorState.NORMAL and sup.events == []


def test_rate_limit_gives_a_ramp_at_du_max() -> None:
    sup = Supervisor(LIMITS, u0=0.10, t0=0.0)
    t, out = run_until(sup, 1.0, 0.14, 0.0)
    # 0.05 m/s * 0.01 s = 0.5 mm per step: after 40 steps 20 mm, then 80 steps 40 mm (capped)
    assert out[39] == pytest.approx(0.12, abs=1e-12)
    assert out[-1] == pytest.approx(0.14, abs=1e-12)


def test_stale_input_holds_then_ramps_to_safe_and_says_so() -> None:
    messages = []
    sup = Supervisor(LIMITS, u0=0.11, t0=0.0, on_event=messages.append)
    t, _ = run_until(sup, 0.2, 0.11, 0.0)
    assert sup.state is SupervisorState.NORMAL
    # input stops at t = 0.2; the MPC keeps offering 0.10 (it would extrapolate stale data)
    t, out = run_until(sup, 3.5, 0.10, t, feed_input=False)
    times = [round(0.2 + 0.01 * (i + 1), 10) for i in range(len(out))]
    stale_at = 0.2 + LIMITS.stale_timeout_s
    for ti, u in zip(times, out):
        if ti <= stale_at + 1e-9:
            continue                      # still fresh: follows the candidate (rate-limited)
        if ti < stale_at + LIMITS.hold_time_s - 1e-9:
            assert u == out[times.index(round(stale_at + 0.01, 10))]   # held
    held = out[times.index(round(stale_at + 0.01, 10))]
    # ramp at 12.5 mm/s towards 0.13 after the hold
    t_ramp = stale_at + LIMITS.hold_time_s
    i = times.index(round(t_ramp + 0.2, 10))
    assert out[i] == pytest.approx(min(held + LIMITS.ramp_rate_m_s * 0.2, LIMITS.safe_u_m),
                                   abs=LIMITS.ramp_rate_m_s * 0.011)
    assert out[-1] == pytest.approx(LIMITS.safe_u_m, abs=1e-12)
    states = [e.state for e in messages]
    assert states == [SupervisorState.HOLD, SupervisorState.RAMP_TO_SAFE]
    assert 'stale' in messages[0].reason
    # input returns: back to normal after recovery_steps good steps, bumpless (rate-limited)
    t_back = t
    t, out = run_until(sup, t + 0.2, 0.10, t)
    assert messages[-1].state is SupervisorState.NORMAL and messages[-1].reason == 'recovered'
    assert messages[-1].t == pytest.approx(t_back + 0.01 * LIMITS.recovery_steps)
    assert out[:LIMITS.recovery_steps - 1] == [LIMITS.safe_u_m] * (LIMITS.recovery_steps - 1)
    assert abs(out[LIMITS.recovery_steps - 1] - LIMITS.safe_u_m) <= LIMITS.du_max_m_s * 0.01 + EPS


def test_solver_failure_and_nan_hold_then_ramp() -> None:
    sup = Supervisor(LIMITS, u0=0.105, t0=0.0)
    for k in range(1, 400):
        t = k * 0.01
        sup.note_input(t)
        u = sup.filter(math.nan if k % 2 else 0.12, t, ok=k % 2 == 0, reason='qp failed')
    # a solver failing every other step never gives recovery_steps good steps in a row: the
    # fault never clears, so the supervisor ramps to safe
    assert SupervisorState.NORMAL not in [e.state for e in sup.events]
    assert sup.state is SupervisorState.RAMP_TO_SAFE and u == pytest.approx(LIMITS.safe_u_m)
    # with recovery_steps = 1 every success ends the fault: no ramp to safe
    one = Supervisor(SupervisorLimits(**{**LIMITS.__dict__, 'recovery_steps': 1}), u0=0.105,
                     t0=0.0)
    for k in range(1, 200):
        t = k * 0.01
        one.note_input(t)
        u = one.filter(math.nan if k % 2 else 0.12, t, ok=k % 2 == 0, reason='qp failed')
    assert SupervisorState.RAMP_TO_SAFE not in [e.state for e in one.events]
    assert u == pytest.approx(0.12)
    sup2 = Supervisor(LIMITS, u0=0.105, t0=0.0)
    out = []
    for k in range(1, 400):
        t = k * 0.01
        sup2.note_input(t)
        out.append(sup2.filter(0.12, t, ok=False, reason='qp failed: maximum iterations'))
    assert out[:49] == [0.105] * 49            # hold for 0.5 s
    assert out[-1] == pytest.approx(LIMITS.safe_u_m)
    assert sup2.events[0].reason == 'qp failed: maximum iterations'


def test_no_input_at_start_holds_then_goes_safe() -> None:
    sup = Supervisor(LIMITS, u0=0.10, t0=0.0)
    out = [sup.filter(0.14, k * 0.01) for k in range(1, 400)]
    assert out[0] == 0.10 and sup.events[0].reason == 'no input received yet'
    assert out[-1] == pytest.approx(LIMITS.safe_u_m)


def test_recovers_within_half_a_second_after_any_fault_clears() -> None:
    """A short fault (one failed solve) and a long one (0.8 s): normal again recovery_steps
    good steps after the last fault, well within 0.5 s, every time."""
    for fault_steps in (1, 80):
        sup = Supervisor(LIMITS, u0=0.12, t0=0.0)
        t = 0.0
        for k in range(1, 400):
            t = round(k * 0.01, 10)
            sup.note_input(t)
            failed = 100 <= k < 100 + fault_steps
            sup.filter(0.12, t, ok=not failed, reason='qp failed')
        cleared = round((100 + fault_steps - 1) * 0.01, 10)
        back = [e for e in sup.events if e.state is SupervisorState.NORMAL]
        assert len(back) == 1
        assert back[0].t - cleared == pytest.approx(0.01 * LIMITS.recovery_steps)
        assert back[0].t - cleared <= 0.5


def test_latched_fault_stays_safe_until_reset() -> None:
    latching = SupervisorLimits(**{**LIMITS.__dict__, 'latch_faults': True})
    sup = Supervisor(latching, u0=0.105, t0=0.0)
    out = []
    for k in range(1, 300):
        t = round(k * 0.01, 10)
        sup.note_input(t)
        out.append(sup.filter(0.11, t, ok=not 10 <= k < 70, reason='qp failed'))
    # the fault reached the ramp (after the 0.5 s hold) and latched: safe, although the solver
    # has been fine for 2.3 s
    assert sup.latched and out[-1] == pytest.approx(latching.safe_u_m)
    assert [e.state for e in sup.events] == [SupervisorState.HOLD, SupervisorState.LATCHED]
    assert sup.clear_latch(3.0)
    outs = [sup.filter(0.11, round(3.0 + 0.01 * i, 10)) for i in range(1, 100)
            if sup.note_input(round(3.0 + 0.01 * i, 10)) is None]
    assert sup.state is SupervisorState.NORMAL and outs[-1] == pytest.approx(0.11)
    assert not sup.clear_latch(4.0)            # nothing latched: a reset does nothing
    # a short fault (held, never ramped) does not latch
    sup2 = Supervisor(latching, u0=0.11, t0=0.0)
    for k in range(1, 100):
        t = round(k * 0.01, 10)
        sup2.note_input(t)
        sup2.filter(0.11, t, ok=not 10 <= k < 20, reason='qp failed')
    assert sup2.state is SupervisorState.NORMAL


@pytest.mark.parametrize('field,value', [('u_min_m', 0.2), ('du_max_m_s', 0.0),
                                         ('safe_u_m', 0.5), ('ramp_rate_m_s', 1.0),
                                         ('hold_time_s', math.nan), ('recovery_steps', 0),
                                         ('latch_faults', 1)])
def test_bad_limits_are_rejected_naming_the_field(field: str, value: float) -> None:
    values = dict(LIMITS.__dict__)
    values[field] = value
    with pytest.raises(ValueError, match=field):
        SupervisorLimits(**values)

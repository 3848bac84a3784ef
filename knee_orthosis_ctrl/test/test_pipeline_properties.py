"""Property test of the whole controller (live reference -> MPC -> supervisor) on garbage input.

The real MPC on the project's knee model, fed NaN/inf/huge/out-of-range references and states,
jumps, repeated, reordered and missing messages and irregular time: every command it emits is
finite, inside the quadriceps stroke and within the speed limit over the elapsed time.
(With tests/test_supervisor.py and test_reference_params.py: >= 10,000 cases in all.)
"""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from knee_orthosis_ctrl.closed_loop import Controller, build_model
from knee_orthosis_ctrl.params import load_controller_params

wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                 st.floats(min_value=-0.5, max_value=2.5),
                 st.sampled_from([math.nan, math.inf, -math.inf, 1e300, 0.0]))
event = st.tuples(
    st.sampled_from(['ref', 'state', 'both', 'none']),
    wild,                                            # flexion (reference or measured)
    wild,                                            # velocity / thigh angle
    st.one_of(st.just(0.01), st.floats(min_value=-0.03, max_value=0.2),
              st.sampled_from([0.0, math.nan])),     # time increment
    st.booleans(),                                   # stamp goes backwards (reordered)
)


@pytest.fixture(scope='module')
def controller() -> Controller:
    params = load_controller_params().replace(horizon_steps=10)
    return Controller(build_model('healthy'), params, compile=False)


valid = st.tuples(st.just('both'), st.floats(min_value=-0.3, max_value=2.2),
                  st.floats(min_value=-8.0, max_value=8.0), st.just(0.01), st.just(False))
SOLVED = {'steps': 0, 'mpc': 0}


@settings(max_examples=500, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(u0=wild, warmup=st.lists(valid, min_size=1, max_size=3),
       events=st.lists(st.one_of(valid, event), min_size=1, max_size=8))
def test_every_command_finite_in_stroke_and_rate_limited(controller: Controller, u0: float,
                                                         warmup: list, events: list) -> None:
    lim = controller.limits
    controller.restart(u0=u0, t0=0.0)
    t = 0.0
    t_prev, u_prev = 0.0, controller.supervisor.last_command
    assert lim.u_min_m <= u_prev <= lim.u_max_m
    for kind, a, b, dt, backwards in warmup + events:
        t_new = t + dt if math.isfinite(dt) else dt
        stamp = t_new - 0.5 if backwards and math.isfinite(t_new) else t_new
        if kind in ('ref', 'both'):
            controller.offer_reference(stamp, a, b, 0.0, now_s=t_new)
        if kind in ('state', 'both'):
            controller.offer_state(stamp, {'knee_flexion': (a, b)})
        step = controller.step(t_new)
        if math.isfinite(t_new):        # the next step prepared between the steps, as the node does
            controller.prepare(t_new + controller.params.dt_s)
        u = step.u
        SOLVED['steps'] += 1
        SOLVED['mpc'] += step.result.solve_time_s > 0.0
        assert math.isfinite(u)
        assert lim.u_min_m <= u <= lim.u_max_m
        if math.isfinite(t_new) and t_new > t_prev:
            assert abs(u - u_prev) <= lim.du_max_m_s * (t_new - t_prev) * (1 + 1e-9) + 1e-12
            t_prev = t_new
        else:
            assert u == u_prev
        u_prev = u
        if math.isfinite(t_new):
            t = t_new


def test_the_property_run_exercised_the_mpc() -> None:
    """Not vacuous: a good share of the steps above went through a real MPC solve."""
    assert SOLVED['steps'] > 1000 and SOLVED['mpc'] > 0.3 * SOLVED['steps'], SOLVED

"""The MPC on the project's knee model: agreement with a full NLP solve, constraints, checks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from knee_model import inputs
from knee_model.dynamics import KneeDynamics
from knee_model.params import load_knee_params

from knee_orthosis_ctrl.mpc import IpoptMpc, Mpc
from knee_orthosis_ctrl.params import load_controller_params
from knee_orthosis_ctrl.reference import RecordedReference, RomLimits


@pytest.fixture(scope='module')
def knee() -> KneeDynamics:
    return KneeDynamics(load_knee_params())


def sine_reference(params, amplitude_rad: float = 0.4, mid_rad: float = 0.5,
                   freq_hz: float = 1.0) -> RecordedReference:
    t = np.arange(0.0, 2.0, params.dt_s)
    return RecordedReference(t, mid_rad + amplitude_rad * np.sin(2 * np.pi * freq_hz * t),
                             RomLimits(params.rom_min_rad, params.rom_max_rad))


def test_rti_first_move_matches_the_full_nlp_solution(knee: KneeDynamics) -> None:
    """Full RTI (linearised at every node) vs ipopt on the same OCP, along a closed loop.

    Once the RTI iterate has converged along the trajectory (after the first steps), its first
    move agrees with the NLP optimum to a small fraction of the per-step speed limit."""
    params = load_controller_params().replace(linearisation_stride=1, horizon_steps=10)
    ref = sine_reference(params)
    mpc = Mpc(knee, params, compile=False)
    nlp = IpoptMpc(knee, params)
    x = knee.initial_state(0.5)
    u = float(knee.input_for_static(0.5)[0])
    step = knee.du_max * params.dt_s
    diffs = []
    for k in range(40):
        win = ref.window(ref.time_s[k], params.horizon_steps, params.dt_s)
        r = mpc.solve(x, win, u_prev=u)
        assert r.ok, r.status
        if k >= 10 and k % 5 == 0:
            ri = nlp.solve(x, win, u_prev=u)
            assert ri.ok, ri.status
            diffs.append(abs(r.u - ri.u))
            nlp.reset()
        u = r.u
        x = knee.step(x, u, inputs.zeros(), params.dt_s)
    assert max(diffs) < 0.02 * step, (diffs, step)


def test_tracks_a_sine_within_a_degree_and_respects_stroke_and_speed(knee: KneeDynamics) -> None:
    params = load_controller_params()
    ref = sine_reference(params)
    mpc = Mpc(knee, params, compile=False)
    x = knee.initial_state(0.5)
    u = float(knee.input_for_static(0.5)[0])
    errors = []
    for k in range(150):
        win = ref.window(ref.time_s[k], params.horizon_steps, params.dt_s)
        r = mpc.solve(x, win, u_prev=u)
        assert r.ok, r.status
        # where the step's time went (bench_controller prints it): each phase ran, within the step
        assert len(r.phase_s) == 3 and min(r.phase_s) > 0.0 and sum(r.phase_s) < r.solve_time_s
        assert knee.u_min <= r.u <= knee.u_max
        assert abs(r.u - u) <= knee.du_max * params.dt_s * (1 + 1e-6)
        assert np.all(np.abs(np.diff(np.r_[u, r.u_plan])) <= knee.du_max * params.dt_s * 1.0001)
        u = r.u
        x = knee.step(x, u, inputs.zeros(), params.dt_s)
        errors.append(x[0] - ref.flexion_rad[k + 1])
    # the sine needs at most 2.5 rad/s, well inside the quadriceps speed: tracking is tight
    assert math.degrees(np.sqrt(np.mean(np.square(errors[20:])))) < 1.0


def test_speed_limit_binds_and_is_reported(knee: KneeDynamics) -> None:
    """A 1 rad step in 10 ms: the first moves are at exactly the speed limit, flagged 'speed'."""
    params = load_controller_params()
    mpc = Mpc(knee, params, compile=False)
    x = knee.initial_state(0.2)
    u = float(knee.input_for_static(0.2)[0])
    t = np.arange(0, 1, params.dt_s)
    ref = RecordedReference(t, np.where(t < 0.005, 0.2, 1.2),
                            RomLimits(params.rom_min_rad, params.rom_max_rad))
    r = mpc.solve(x, ref.window(0.01, params.horizon_steps, params.dt_s), u_prev=u)
    assert r.ok
    assert abs(r.u - u) == pytest.approx(knee.du_max * params.dt_s, rel=1e-6)
    assert 'speed' in r.binding


def test_rom_limit_clips_what_the_controller_aims_for(knee: KneeDynamics) -> None:
    """Reference at 100 deg with a 0..60 deg range of motion: the knee settles at the limit."""
    params = load_controller_params().replace(healthy_rom_max_rad=math.radians(60.0))
    rom = RomLimits(params.rom_min_rad, params.rom_max_rad)
    t = np.arange(0, 3, params.dt_s)
    ref = RecordedReference(t, np.full_like(t, math.radians(100.0)), rom)
    mpc = Mpc(knee, params, rom=rom, compile=False)
    x = knee.initial_state(0.5)
    u = float(knee.input_for_static(0.5)[0])
    for k in range(200):
        r = mpc.solve(x, ref.window(t[k], params.horizon_steps, params.dt_s), u_prev=u)
        assert r.ok
        u = r.u
        x = knee.step(x, u, inputs.zeros(), params.dt_s)
    assert math.degrees(x[0]) == pytest.approx(60.0, abs=0.5)


@pytest.mark.parametrize('solver', ['daqp', 'qpoases'])
def test_failed_qp_is_reported_not_hidden(knee: KneeDynamics, solver: str) -> None:
    """DAQP (the default) or qpOASES allowed a single iteration / working-set recalculation
    cannot solve the first (cold) QP: the step must come back ok=False with the solver's status,
    the command unchanged."""
    params = load_controller_params().replace(qp_max_iter=1, qp_solver=solver)
    mpc = Mpc(knee, params, compile=False)
    x = knee.initial_state(0.2)
    u = float(knee.input_for_static(0.2)[0])
    t = np.arange(0, 1, params.dt_s)
    ref = RecordedReference(t, np.full_like(t, 1.2), RomLimits(params.rom_min_rad,
                                                                params.rom_max_rad))
    r = mpc.solve(x, ref.window(0.0, params.horizon_steps, params.dt_s), u_prev=u)
    assert not r.ok and 'QP solver reported failure' in r.status
    assert r.u == u


def test_solution_check_rejects_bad_solutions(knee: KneeDynamics) -> None:
    """The check on top of the status: start state, stroke, speed, constraint rows, finiteness."""
    params = load_controller_params()
    mpc = Mpc(knee, params, compile=False)
    pb = mpc.problem
    N = pb.N
    x0 = knee.initial_state(0.3)
    X = np.tile(x0.reshape(-1, 1), (1, N + 1))
    v = np.zeros(N + pb.ns)
    rows = np.zeros(3)
    lo, hi = -np.ones(3), np.ones(3)
    assert mpc._check(v, rows, lo, hi, X, x0, 0.0) is None
    bad = X.copy()
    bad[0, 0] += 0.01
    assert 'measured state' in mpc._check(v, rows, lo, hi, bad, x0, 0.0)
    v_out = v.copy()
    v_out[3] = 1.01
    assert 'stroke' in mpc._check(v_out, rows, lo, hi, X, x0, 1.0)
    v_fast = v.copy()
    v_fast[0] = 3 * pb.du_step_scaled
    assert 'speed' in mpc._check(v_fast, rows, lo, hi, X, x0, 0.0)
    assert 'constraints' in mpc._check(v, np.array([0.0, 2.0, 0.0]), lo, hi, X, x0, 0.0)
    assert 'non-finite' in mpc._check(v, np.array([0.0, np.nan, 0.0]), lo, hi, X, x0, 0.0)


def test_non_finite_inputs_fail_cleanly(knee: KneeDynamics) -> None:
    params = load_controller_params()
    mpc = Mpc(knee, params, compile=False)
    ref = sine_reference(params)
    win = ref.window(0.0, params.horizon_steps, params.dt_s)
    r = mpc.solve(np.array([math.nan, 0.0]), win, u_prev=0.25)
    assert not r.ok and 'non-finite' in r.status and r.u == 0.25
    with pytest.raises(ValueError, match='state must have 2'):
        mpc.solve(np.zeros(3), win)
    with pytest.raises(ValueError, match='reference window'):
        mpc.solve(np.zeros(2), ref.window(0.0, 3, params.dt_s))


def test_daqp_and_qpoases_solve_the_same_qps_to_the_same_move() -> None:
    """The default QP solver (DAQP, a dual active-set method, cold at each step) and qpOASES
    (primal active set, hot-started) on the same real-time-iteration QPs: the orthosis closed
    loop on the bundled walk with the ground loads, each step's QP solved by both from the same
    linearisation (the same warm-start plan).  The QP is strictly convex, so its minimiser is
    unique: both must succeed and give the same first move within 1 um (the stroke is 40 mm,
    the speed limit 2.3 mm per step), also where the speed and range-of-motion limits bind
    (measured: 1.3e-13 m at most over the 293 steps)."""
    from knee_orthosis_ctrl.closed_loop import build_loop
    from knee_orthosis_ctrl.simulate_cli import _default_input
    setup = build_loop('orthosis', _default_input(), 'left', stance=True)
    mpc = setup.loop.controller.mpc
    assert setup.params.qp_solver == 'daqp'
    twin = Mpc(mpc.problem.model, setup.params.replace(qp_solver='qpoases'), rom=mpc.problem.rom)
    own_solve = mpc.solve
    moves: list[tuple[float, float]] = []
    binding: set[str] = set()

    def both(x, window, w=None, u_prev=None):
        twin._v, twin._u_last = mpc._v, mpc._u_last
        if mpc._v is None:
            twin.reset()
        other = twin.solve(x, window, w, u_prev)
        r = own_solve(x, window, w, u_prev)
        assert r.ok and other.ok, (r.status, other.status)
        moves.append((r.u, other.u))
        binding.update(r.binding)
        return r

    mpc.solve = both
    setup.loop.run(setup.n_steps)
    diff = np.abs(np.diff(np.array(moves), axis=1))
    assert len(moves) == setup.n_steps
    assert float(diff.max()) <= 1e-6, float(diff.max())
    assert {'speed', 'rom'} <= binding, binding

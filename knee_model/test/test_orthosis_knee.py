"""The orthosis on the project's knee (four-bar linkage dynamics without muscles, PassiveKnee):
statics, ligament loads under orthosis actuation, energy balance with the knee's damping."""
import math
from pathlib import Path

import numpy as np
import pytest

from knee_model import inputs
from knee_model.orthosis import OrthosisDynamics, load_orthosis_params
from knee_model.params import load_knee_params

DEG = math.pi / 180.0
ZERO_W = inputs.zeros()


@pytest.fixture(scope='module')
def model() -> OrthosisDynamics:
    return OrthosisDynamics(load_knee_params(), load_orthosis_params())


def test_static_holds_and_ligament_loads_balance_the_strap_forces(model):
    """Held statically by the orthosis: no acceleration, and the femur -> tibia wrench recovered
    from the knee's free bodies with the strap loads passes through the instantaneous centre
    (its moment there is zero only if the strap loads given to the knee are the ones in f)."""
    for q in np.array([5, 20, 40, 60, 90]) * DEG:
        x, u = model.static_equilibrium(float(q))
        assert np.max(np.abs(np.array(model.f(x, u, ZERO_W)).ravel())) < 1e-8
        out = model.outputs(x, u, ZERO_W)
        assert abs(out['femur_wrench_moment_nm']) < 1e-9
        assert out['quadriceps_tension_n'] == 0.0 and out['hamstring_tension_n'] == 0.0   # passive knee
        for name in ('acl_tension_n', 'pcl_tension_n', 'contact_force_n'):
            assert out[name] >= 0.0
        assert out['acl_tension_n'] + out['pcl_tension_n'] + out['contact_force_n'] > 1.0
        if q >= 20 * DEG:                            # holding the flexed shank against gravity
            assert out['hinge_torque_nm'] > 0.0


def test_ligament_wrench_consistent_in_motion_with_a_moving_femur(model):
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = model.initial_state(0.6) + rng.uniform([-0.4, -4, -0.4, -4, -0.01, -0.2], [0.8, 4, 0.8, 4, 0.01, 0.2])
        u = rng.uniform(model.u_min, model.u_max)
        w = inputs.thigh(*rng.uniform([-0.5, -3, -20], [0.6, 3, 20]))
        out = model.outputs(x, u, w)
        assert abs(out['femur_wrench_moment_nm']) < 1e-8
        qdd = float(np.array(model.f(x, u, w))[1, 0])
        assert out['knee_flexion_acc_rad_s2'] == pytest.approx(qdd, rel=1e-9, abs=1e-9)


def test_energy_balance_with_the_four_bar_knee(model):
    """Fixed femur, 20 -> 70 deg move: change of energy (knee incl. its passive end-range
    potential, orthosis, rotor, straps) = screw work - strap dissipation - knee damping."""
    c_knee = model.knee_params.passive_damping_nm_s_rad
    dt, n = 0.001, 800
    x = model.initial_state(20 * DEG)
    s0, s1 = float(model.linkage.screw_length(20 * DEG)), float(model.linkage.screw_length(70 * DEG))
    e0 = model.energy(x)['total_j']
    work, abs_work = 0.0, 0.0

    def power(o):
        return o['screw_power_w'] - o['strap_dissipation_w'] - c_knee * o['knee_flexion_rate_rad_s'] ** 2

    for i in range(n):
        u = s0 + (s1 - s0) * min(1.0, i * dt / 0.5)
        p0 = power(model.outputs(x, u, ZERO_W))
        sp0 = abs(model.outputs(x, u, ZERO_W)['screw_power_w'])
        x = model.step(x, u, ZERO_W, dt)
        o1 = model.outputs(x, u, ZERO_W)
        work += 0.5 * (p0 + power(o1)) * dt
        abs_work += 0.5 * (sp0 + abs(o1['screw_power_w'])) * dt
    de = model.energy(x)['total_j'] - e0
    assert model.energy(x)['knee_j'] != 0.0
    assert abs_work > 1.0
    assert de == pytest.approx(work, abs=0.01 * abs_work)
    assert x[0] == pytest.approx(70 * DEG, abs=5 * DEG)


def test_output_function_carries_the_knee_outputs_like_the_numeric_path(model):
    """The knee's outputs inside the casadi output_function (for the plant stepper and the MPC)
    equal the knee's own numeric recovery with the two strap forces as one equivalent force."""
    from knee_model.orthosis import equivalent_force
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = model.initial_state(0.8) + rng.uniform(-0.2, 0.2, 6) * np.array([1, 10, 1, 10, 0.05, 1])
        u, w = rng.uniform(model.u_min, model.u_max), inputs.thigh(*rng.uniform([-0.5, -3, -20], [0.6, 3, 20]))
        out = model.outputs(x, u, w)
        vals = [np.array(v).ravel() for v in model._f_tibia_load(x, [u], w)]
        force, point = equivalent_force(*vals)
        ref = model.knee.outputs(float(x[0]), float(x[1]), w, force, point, out['knee_flexion_acc_rad_s2'])
        for name in ('acl_tension_n', 'pcl_tension_n', 'contact_force_n', 'patellar_ligament_tension_n'):
            assert out[name] == pytest.approx(ref[name], rel=1e-9, abs=1e-9)
        # equivalent force: same resultant and same moment about the origin as the two straps
        m2 = sum(vals[i + 1][0] * vals[i][1] - vals[i + 1][1] * vals[i][0] for i in (0, 2))
        assert point[0] * force[1] - point[1] * force[0] == pytest.approx(m2, rel=1e-9, abs=1e-12)


def test_plant_stepper_integrates_the_orthosis_model(model):
    """One tick = 10 RK4 substeps; the loads are their trapezoidal mean over the substep states
    (the tick's start included), the kinematic outputs the values at the tick's end."""
    from knee_model.compiled import PlantStepper
    ps = PlantStepper(model, 10, compile_c=False)
    x = model.initial_state(0.3)
    u = float(model.linkage.screw_length(0.8))
    x1, y = ps.tick(x, np.array([u]), ZERO_W, 0.001)
    assert np.allclose(x1, model.step(x, u, ZERO_W, 0.01), atol=1e-12)
    out = dict(zip(ps.output_names, np.asarray(y).ravel()))
    states = [np.asarray(x, float)]
    for _ in range(10):
        states.append(model.step(states[-1], u, ZERO_W, 0.001))
    samples = [model.outputs(s, u, ZERO_W) for s in states]
    assert {'acl_tension_n', 'shank_strap_force_n', 'motor_torque_nm', 'knee_flexion_acc_rad_s2'} <= set(
        ps.mean_output_names)
    assert not {'hinge_angle_rad', 'knee_flexion_rad', 'screw_length_m'} & set(ps.mean_output_names)
    for k in ('acl_tension_n', 'shank_strap_force_n', 'motor_torque_nm'):
        vals = np.array([o[k] for o in samples])
        mean = (0.5 * vals[0] + vals[1:-1].sum() + 0.5 * vals[-1]) / 10
        assert out[k] == pytest.approx(mean, rel=1e-9, abs=1e-9), k
    assert out['hinge_angle_rad'] == pytest.approx(samples[-1]['hinge_angle_rad'], abs=1e-12)
    assert out['knee_flexion_rad'] == pytest.approx(samples[-1]['knee_flexion_rad'], abs=1e-12)
    # a load that changes within the tick: the mean is not the end value
    assert abs(out['motor_torque_nm'] - samples[-1]['motor_torque_nm']) > 1e-6


EARLIER_FOUR_BAR = Path(__file__).resolve().parent / 'data' / 'earlier_four_bar.yaml'
#: Largest admissible change of ACL, PCL or contact force per degree of flexion in the static holds.
#: The femur->tibia force held here is at most ~65 N and turns with the tibia by 1 deg per deg;
#: with a split margin of >= 16.7 deg its coefficients change by at most a few N per degree, so
#: 3 N/deg means no member can go from slack to the whole load in less than ~15 deg.
MAX_JUMP_N_PER_DEG = 3.0
SPLIT = ('acl_tension_n', 'pcl_tension_n', 'contact_force_n')


def _holds(model: OrthosisDynamics, q_deg: np.ndarray) -> dict[str, np.ndarray]:
    rows = []
    for q in q_deg * DEG:
        x, u = model.static_equilibrium(float(q))
        o = model.outputs(x, u, ZERO_W)
        rows.append([o[k] for k in SPLIT + ('ligament_split_margin_rad', 'ligament_split_residual_n')])
    r = np.array(rows)
    return {k: r[:, i] for i, k in enumerate(SPLIT + ('margin', 'residual'))}


def _max_jump_per_deg(h: dict[str, np.ndarray], step_deg: float) -> float:
    return max(float(np.max(np.abs(np.diff(h[k])))) for k in SPLIT) / step_deg


def test_ligament_and_contact_forces_continuous_in_flexion(model):
    """Static holds by the orthosis (hinge at the condyle centre, the case of the earlier
    ~160 N PCL/contact spike near 60-65 deg) every degree from 0 to 110 deg: the split stays
    well posed (margin > 0), balances the femur->tibia force exactly, and no force jumps."""
    q_deg = np.arange(0.0, 110.01, 1.0)
    h = _holds(model, q_deg)
    assert np.min(h['margin']) > 16.0 * DEG
    assert np.max(h['residual']) < 1e-9
    assert _max_jump_per_deg(h, 1.0) < MAX_JUMP_N_PER_DEG
    # the slack member changes as physics says: PCL and ACL share the hold from extension, the
    # ACL goes slack in deep flexion and the contact takes over (one member slack throughout)
    assert np.all(np.min(np.column_stack([h[k] for k in SPLIT]), axis=1) < 1e-9)
    assert h['acl_tension_n'][0] > 20.0 and h['acl_tension_n'][-1] == 0.0 and h['contact_force_n'][-1] > 20.0


def test_earlier_four_bar_shows_the_toggle_and_the_unbalanced_rest():
    """The geometry that produced the spike: the PCL turns parallel to the plateau normal near
    70 deg, so the margin goes through 0; before that the rigid split needs large opposed PCL
    and contact forces (the same continuity check fails there), after it no tension-only /
    compression-only split exists and the unbalanced rest is reported instead of hidden."""
    old = OrthosisDynamics(load_knee_params(EARLIER_FOUR_BAR), load_orthosis_params())
    q_deg = np.arange(50.0, 80.01, 1.0)
    h = _holds(old, q_deg)
    crossing = float(q_deg[np.argmax(h['margin'] < 0.0)])
    assert 66.0 <= crossing <= 72.0 and np.all(np.diff(h['margin']) < 0)
    assert _max_jump_per_deg(h, 1.0) > 5 * MAX_JUMP_N_PER_DEG
    before, after = h['margin'] > 0.0, h['margin'] < -1.0 * DEG
    assert np.max(h['residual'][before]) < 1e-9
    assert np.min(h['residual'][after]) > 1.0            # N: several newtons cannot be balanced


def _thigh_and_intent(thigh_rad: float, intended_rad: float) -> np.ndarray:
    return inputs.vector({'thigh_angle_rad': thigh_rad, 'thigh_rate_rad_s': 0.0, 'thigh_acc_rad_s2': 0.0,
                          'intended_knee_flexion_rad': intended_rad})


def test_assisted_knee_adds_the_patients_own_muscles_to_the_orthosis(model):
    """Assist mode (issue 9 section 2): the knee in the orthosis with its own weakened muscles.
    In the same state, command and inputs, the knee's acceleration differs from the passive
    knee's by exactly the muscles' moment over the knee's inertia, the muscles being the healthy
    model's servo driven to the quadriceps length at the intended angle (KneeDynamics with that
    set-point), their quadriceps capped at quadriceps_strength of the healthy limit; the
    orthosis's own rows see the muscles only through the knee's motion, so they are unchanged at
    that instant; with no strength and no hamstrings the assisted knee is the passive one."""
    import casadi as ca
    from knee_model.dynamics import AssistedKnee, KneeDynamics

    weak = load_knee_params().replace(quadriceps_strength=0.1)
    assist = OrthosisDynamics(weak, load_orthosis_params(), knee=AssistedKnee(weak))
    passive = OrthosisDynamics(weak, load_orthosis_params())
    healthy = KneeDynamics(weak)
    x, u = passive.static_equilibrium(40 * DEG)
    for intended_deg in (10.0, 40.0, 70.0):
        w = _thigh_and_intent(0.2, intended_deg * DEG)
        xa, xp = (np.array(m.f(x, u, w)).ravel() for m in (assist, passive))
        lq = float(healthy.linkage.pose_function(q=intended_deg * DEG)['quadriceps_length_m'])
        q, qd = ca.SX.sym('q'), ca.SX.sym('qd')
        muscles = healthy.muscle_forces_sx(q, qd, lq, healthy.linkage.pose_sx(q))
        moment = ca.Function('m', [q, qd], [muscles['moment_nm']])
        m_k = float(healthy.mass_function(x[0]))
        assert xa[1] - xp[1] == pytest.approx(float(moment(x[0], x[1])) / m_k, rel=1e-9, abs=1e-9)
        assert np.allclose(np.delete(xa, 1), np.delete(xp, 1), rtol=1e-12, atol=1e-12)
        out = assist.outputs(x, u, w)
        # the quadriceps pulls to extend toward 10 deg, within its 600 N (0.1 x 6000 N) limit;
        # the hamstrings pull toward 70 deg
        f_q, f_h = out['quadriceps_tension_n'], out['hamstring_tension_n']
        assert f_q <= 0.1 * weak.quadriceps_max_force_n + 1e-6
        if intended_deg < 40.0:
            assert f_q > 100.0 and f_h < 1.0
        if intended_deg > 40.0:
            assert f_h > 100.0 and f_q < 1.0
    # held statically, the patient holds the pose the knee is in (intends q): the muscles are
    # idle and the orthosis holds the knee as it holds the passive one, within 0.1 mm of screw
    for q_deg in (15.0, 60.0):
        xa, ua = assist.static_equilibrium(q_deg * DEG)
        xp, up = passive.static_equilibrium(q_deg * DEG)
        assert ua == pytest.approx(up, abs=1e-4) and np.allclose(xa, xp, atol=2e-3)
        held = assist.outputs(xa, ua, _thigh_and_intent(0.0, q_deg * DEG))
        assert held['quadriceps_tension_n'] < 20.0 and held['hamstring_tension_n'] < 20.0
    limp = weak.replace(quadriceps_strength=0.0, hamstring_max_force_n=0.0)
    w = _thigh_and_intent(0.2, 10 * DEG)
    lame = OrthosisDynamics(limp, load_orthosis_params(), knee=AssistedKnee(limp))
    assert np.allclose(np.array(lame.f(x, u, w)).ravel(), np.array(passive.f(x, u, w)).ravel(),
                       rtol=1e-12, atol=1e-12)

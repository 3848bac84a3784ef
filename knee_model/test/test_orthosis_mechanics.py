"""Orthosis mechanics without the knee: linkage position analysis, statics, drive, parameters.

Tolerances are stated next to each assertion; the checks compare independent computations
(closed form vs loop-closure residual, virtual work vs free-body statics, ANCHORS.md formulas).
"""
import math
from pathlib import Path

import numpy as np
import pytest

from knee_model.orthosis import (
    DEFAULT_ORTHOSIS_YAML, OrthosisDrive, OrthosisGeometryError, OrthosisLinkage, OrthosisParams,
    OrthosisParamsError, load_orthosis_params)

DEG = math.pi / 180.0


@pytest.fixture(scope='module')
def params() -> OrthosisParams:
    return load_orthosis_params()


@pytest.fixture(scope='module')
def linkage(params) -> OrthosisLinkage:
    return OrthosisLinkage(params)


# non-default geometry: guide tilted, hinge misaligned, other pin -> the checks are not tuned to one case
ALT = dict(guide_inclination_rad=0.12, hinge_offset_anterior_m=0.012, hinge_offset_proximal_m=-0.008,
           shank_pin_anterior_m=0.05, shank_pin_proximal_m=0.035, patella_link_length_m=0.12)


def test_default_yaml_is_the_dataclass_default(params):
    assert DEFAULT_ORTHOSIS_YAML.is_file()
    assert params == OrthosisParams()


def test_every_field_has_a_descriptor_range_containing_its_default():
    import dataclasses
    from knee_model.orthosis import ORTHOSIS_PARAMETER_SPECS
    base = OrthosisParams()
    assert set(ORTHOSIS_PARAMETER_SPECS) == {f.name for f in dataclasses.fields(base)}
    for name, spec in ORTHOSIS_PARAMETER_SPECS.items():
        assert spec.description and spec.min_value <= getattr(base, name) <= spec.max_value, name


def test_mass_budget_is_the_thesis_total(params):
    # thesis section 6.4: "The total weight of the orthosis ... is 5.5 kg, including the battery"
    assert params.total_mass_kg == pytest.approx(5.5, abs=1e-12)
    assert all(m > 0 for m in params.mass_budget_kg().values())


@pytest.mark.parametrize('changes', [{}, ALT])
def test_forward_position_closes_the_loop_and_inverts(changes):
    lk = OrthosisLinkage(OrthosisParams().replace(**changes))
    th = np.linspace(-10 * DEG, 120 * DEG, 53)
    s = lk.screw_length(th)
    res = np.array([lk.loop_residual(t, v) for t, v in zip(th, s)])
    assert np.max(np.abs(res)) < 1e-14          # m^2; L^2 ~ 1e-2
    assert np.all(np.diff(s) > 0)               # screw lengthens monotonically with flexion
    assert np.max(np.abs(lk.hinge_angle(s) - th)) < 1e-10
    # the link length is really L at every pose (points, not the residual function)
    for t in th[::10]:
        pts = lk.points(float(t))
        assert np.linalg.norm(pts['rod_end'] - pts['pin']) == pytest.approx(lk.params.patella_link_length_m, abs=1e-12)
        assert np.linalg.norm(pts['pin'] - pts['hinge']) == pytest.approx(lk.pin_radius_m, abs=1e-12)


@pytest.mark.parametrize('changes', [{}, ALT])
def test_transmission_ratio_is_the_implicit_derivative_of_the_loop_closure(changes):
    lk = OrthosisLinkage(OrthosisParams().replace(**changes))
    h = 1e-6
    for t in np.linspace(-5 * DEG, 115 * DEG, 13):
        s = float(lk.screw_length(t))
        g_th = (lk.loop_residual(t + h, s) - lk.loop_residual(t - h, s)) / (2 * h)
        g_s = (lk.loop_residual(t, s + h) - lk.loop_residual(t, s - h)) / (2 * h)
        assert float(lk.transmission_ratio(t)) == pytest.approx(-g_th / g_s, rel=1e-7)


@pytest.mark.parametrize('changes', [{}, ALT])
def test_virtual_work_screw_force_against_hinge_torque(changes):
    """tau_h dtheta = F ds: the free-body statics of the two-force "patella" link must give the
    same hinge torque as F ds/dtheta, and a finite virtual displacement the same work."""
    lk = OrthosisLinkage(OrthosisParams().replace(**changes))
    for t in np.linspace(-5 * DEG, 115 * DEG, 9):
        for force in (-1500.0, 250.0):
            tau_statics = lk.hinge_torque_from_screw_force_statics(float(t), force)
            assert tau_statics == pytest.approx(force * float(lk.transmission_ratio(t)), rel=1e-9)
            d = 1e-5
            ds = float(lk.screw_length(t + d) - lk.screw_length(t - d))
            assert tau_statics * 2 * d == pytest.approx(force * ds, rel=1e-8)


def test_default_range_and_moment_arm(params, linkage):
    th_min, th_max = linkage.hinge_angle(np.array([params.screw_stroke_min_m, params.screw_stroke_max_m]))
    # the stroke covers the rehabilitation range 0-90 deg and stops hyperextension before 10 deg (ANCHORS.md)
    assert -10 * DEG < th_min < 0.0
    assert th_max > 90 * DEG
    linkage.check_range(th_min, th_max)
    arm = linkage.transmission_ratio(np.linspace(0, 90 * DEG, 19))
    # comparable with the patellar-tendon moment arm it imitates, 20-50 mm (ANCHORS.md), never a dead point
    assert arm.min() > 0.02 and arm.max() < 0.07


def test_short_link_is_rejected_with_the_field_name():
    with pytest.raises(OrthosisGeometryError, match='patella_link_length_m'):
        OrthosisLinkage(OrthosisParams().replace(patella_link_length_m=0.005))
    with pytest.raises(OrthosisGeometryError, match='dead point'):
        OrthosisLinkage(OrthosisParams().replace(patella_link_length_m=0.02))
    lk = OrthosisLinkage(OrthosisParams().replace(shank_pin_anterior_m=0.05, shank_pin_proximal_m=-0.03,
                                                  guide_offset_anterior_m=0.06, patella_link_length_m=0.14))
    with pytest.raises(OrthosisGeometryError, match='dead point'):   # pin below the hinge: dead point in flexion
        lk.check_range(0.0, 120 * DEG)


def test_screw_force_is_the_ball_screw_formula(params):
    drv = OrthosisDrive(params)
    tau_m, omega = 0.3, 200.0
    screw_torque = params.belt_ratio * tau_m
    # ANCHORS.md: F = 2 pi eta T / p
    f_fwd = 2 * math.pi * params.screw_efficiency_forward * screw_torque / params.screw_lead_m
    assert float(drv.screw_force_sx(tau_m, omega)) == pytest.approx(f_fwd, rel=1e-12)
    # back-driven well outside the blend band: F = 2 pi T / (p eta_b)
    f_back = 2 * math.pi * screw_torque / (params.screw_lead_m * params.screw_efficiency_back)
    assert float(drv.screw_force_sx(tau_m, -omega)) == pytest.approx(f_back, rel=1e-9)
    top = min(params.motor_max_speed_rad_s, params.motor_no_load_speed_rad_s)
    assert drv.max_screw_speed_m_s == pytest.approx(
        top / params.belt_ratio / (2 * math.pi) * params.screw_lead_m, rel=1e-12)


def test_power_balance_of_the_transmission(params):
    """Driving: motor power >= mechanical power out / eta_f (equality for the ideal-inertia model);
    back-driven: the motor never receives more than the load delivers (no energy created outside
    the numerical blend band, where the excess is bounded by (1 - eta_f) * blend power)."""
    drv = OrthosisDrive(params)
    rng = np.random.default_rng(4)
    for tau_m, screw_speed in rng.uniform([-0.8, -0.25], [0.8, 0.25], size=(2000, 2)):
        omega = drv.gain_rad_m * screw_speed
        p_motor = tau_m * omega
        p_out = float(drv.screw_force_sx(tau_m, omega)) * screw_speed
        if p_motor >= 0:   # driving
            assert p_motor >= p_out / params.screw_efficiency_forward - 1e-9
            assert p_out >= 0
        else:              # back-driven: the load delivers -p_out, the motor absorbs -p_motor
            bound = (1 - params.screw_efficiency_forward) * 3 * params.efficiency_blend_power_w
            assert -p_out >= -p_motor - bound
            if -p_motor > 3 * params.efficiency_blend_power_w:
                assert -p_motor == pytest.approx(-p_out * params.screw_efficiency_back, rel=1e-3)


def test_reflected_inertia_matches_rotor_kinetic_energy(params, linkage):
    drv = OrthosisDrive(params)
    th, th_dot = 60 * DEG, 3.0
    s_dot = float(linkage.transmission_ratio(th)) * th_dot
    w_motor = drv.gain_rad_m * s_dot
    ke = 0.5 * params.motor_rotor_inertia_kg_m2 * w_motor ** 2 + \
        0.5 * params.screw_inertia_kg_m2 * (w_motor / params.belt_ratio) ** 2
    j = float(drv.reflected_inertia_kg_m2(linkage.transmission_ratio(th)))
    assert 0.5 * j * th_dot ** 2 == pytest.approx(ke, rel=1e-12)


def test_servo_saturates_at_motor_limits(params):
    drv = OrthosisDrive(params)
    # far from the set-point: the speed command saturates at max speed, the torque at peak torque
    assert float(drv.servo_torque_sx(params.screw_stroke_max_m, params.screw_stroke_min_m, 0.0)) == \
        pytest.approx(params.motor_peak_torque_nm, rel=1e-3)
    at_speed = float(drv.servo_torque_sx(params.screw_stroke_max_m, params.screw_stroke_min_m,
                                         params.motor_no_load_speed_rad_s))
    assert abs(at_speed) < 0.02 * params.motor_peak_torque_nm        # the envelope's 1 % floor
    # commands outside the stroke are clamped to the stroke
    assert float(drv.servo_torque_sx(1.0, params.screw_stroke_max_m, 0.0)) == pytest.approx(0.0, abs=1e-12)


def test_motor_envelope_is_the_current_limit_and_the_torque_speed_line(params):
    """maxon EC 45 flat 70 W, 24 V (docs/orthosis.md): the drive gives the current limit at rest,
    the supply voltage's torque-speed line while motoring, the current limit while braking, and no
    driving torque beyond the no-load speed; current, voltage and electrical power follow from the
    torque constant and the line (R = k_t^2 w0 / tau_stall)."""
    drv = OrthosisDrive(params)
    t_p, t_s, w0, kt = (params.motor_peak_torque_nm, params.motor_stall_torque_nm,
                        params.motor_no_load_speed_rad_s, params.motor_torque_constant_nm_a)
    far_up, far_down = params.screw_stroke_max_m, params.screw_stroke_min_m   # set-point, length

    def servo(setpoint: float, length: float, speed: float) -> float:
        return float(drv.servo_torque_sx(setpoint, length, speed))

    assert servo(far_up, far_down, 0.0) == pytest.approx(t_p, rel=1e-3)       # current limit at rest
    for frac in (0.6, 0.8, 0.9):                                               # motoring on the line
        w = frac * w0
        line = t_s * (1.0 - frac)
        tau = float(drv.motor_torque_limit(w))
        assert tau <= min(t_p, line) + 1e-4 * t_p                              # not above the line
        assert tau >= min(t_p, line) - 0.011 * t_p                             # rounded by 1 % of peak
        volts = float(drv.motor_voltage_v(tau, w))
        assert volts <= drv.supply_voltage_v * (1 + 1e-4)                      # within the supply
    # braking (torque against the speed) is limited by the current alone
    assert float(drv.motor_torque_limit(0.8 * w0, positive=False)) == pytest.approx(t_p, rel=0.01)
    # at the no-load speed there is no driving torque left (the 1 % floor only)
    assert float(drv.motor_torque_limit(w0)) < 0.02 * t_p
    # the servo drives on the envelope: far from its set-point at 0.8 w0 it gives the line's torque
    assert servo(far_up, far_down, 0.8 * w0) == pytest.approx(float(drv.motor_torque_limit(0.8 * w0)),
                                                              rel=0.02)
    # catalogue consistency: R from the line (0.573 ohm in the catalogue), U = k_t w0 (24 V)
    assert drv.winding_resistance_ohm == pytest.approx(0.573, rel=0.02)
    assert drv.supply_voltage_v == pytest.approx(24.0, rel=0.02)
    # electrical power = mechanical + copper loss; current = torque / k_t
    tau, w = 0.5, 200.0
    amps = float(drv.motor_current_a(tau))
    assert amps == pytest.approx(tau / kt)
    assert float(drv.motor_voltage_v(tau, w)) * amps == pytest.approx(tau * w + drv.winding_resistance_ohm
                                                                       * amps ** 2, rel=1e-12)
    # the largest power on the envelope: at the corner of the current limit and the line,
    # w1 = w0 (1 - t_p / t_s), P = t_p w1 (the line's own maximum, at w0/2, lies beyond t_p)
    w1 = w0 * (1.0 - t_p / t_s)
    assert drv.ratings()['motor_power_max_w'] == pytest.approx(t_p * w1, rel=0.01)
    assert drv.max_screw_speed_m_s == pytest.approx(min(params.motor_max_speed_rad_s, w0) / drv.gain_rad_m)


def test_end_stops_push_back_into_the_stroke(params):
    drv = OrthosisDrive(params)
    assert float(drv.end_stop_force_sx(params.screw_stroke_max_m + 1e-3)) == pytest.approx(-200.0, rel=0.06)
    assert float(drv.end_stop_force_sx(params.screw_stroke_min_m - 1e-3)) == pytest.approx(200.0, rel=0.06)
    assert abs(float(drv.end_stop_force_sx(0.5 * (params.screw_stroke_min_m + params.screw_stroke_max_m)))) < 1e-6


def test_kinematic_sliding_of_a_misaligned_hinge_on_a_pure_rotation_knee():
    """First-order cuff sliding for a hinge offset e: s = 2 e sin(theta/2) (ANCHORS.md); hinge on
    the knee's axis: no sliding."""
    for ex, ey in ((0.0, 0.0), (0.015, 0.0), (0.0, -0.02), (0.019, 0.019)):
        lk = OrthosisLinkage(OrthosisParams().replace(hinge_offset_anterior_m=ex, hinge_offset_proximal_m=ey))
        e = math.hypot(ex, ey)
        for q in np.linspace(0, 110 * DEG, 12):
            sl = lk.kinematic_sliding(-q, np.zeros(2))      # pure rotation about the condyle centre
            assert np.linalg.norm(sl) == pytest.approx(2 * e * math.sin(q / 2), abs=1e-15)


# ---------------------------------------------------------------- parameter files
def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / 'orthosis.yaml'
    p.write_text(text)
    return p


def test_ros_form_ignores_other_node_fields(tmp_path):
    p = _write(tmp_path, 'model_node:\n  ros__parameters:\n    condyle_radius_m: 0.03\n    screw_lead_m: 0.004\n')
    assert load_orthosis_params(p).screw_lead_m == 0.004


@pytest.mark.parametrize('text, match', [
    ('screw_lead: 0.004\n', "unknown field 'screw_lead'"),
    ('screw_lead_m: fast\n', "'screw_lead_m' must be a number"),
    ('screw_lead_m: -0.004\n', "'screw_lead_m' = -0.004 outside"),
    ('screw_efficiency_back: 1.2\n', "'screw_efficiency_back' = 1.2 outside"),
    ('screw_stroke_min_m: 0.3\n', 'screw_stroke_min_m'),
    ('motor_peak_torque_nm: .nan\n', "'motor_peak_torque_nm' must be finite"),
    ('- 1\n- 2\n', 'mapping'),
    ('model_node: 3\n', 'ros__parameters'),
])
def test_bad_files_give_one_line_errors_naming_file_and_field(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(OrthosisParamsError, match=match) as ei:
        load_orthosis_params(p)
    assert str(p) in str(ei.value) and '\n' not in str(ei.value)


def test_mapping_from_a_node_parameter_set():
    from knee_model.orthosis import params_from_mapping
    node = {'screw_lead_m': 0.004, 'condyle_radius_m': 0.03, 'mode': 'orthosis'}
    with pytest.raises(OrthosisParamsError, match="node: unknown field 'condyle_radius_m'"):
        params_from_mapping(node, source='node')
    assert params_from_mapping(node, source='node', ignore_unknown=True).screw_lead_m == 0.004


def test_missing_file_is_an_oserror_naming_it(tmp_path):
    with pytest.raises(OSError, match='nope.yaml'):
        load_orthosis_params(tmp_path / 'nope.yaml')


def test_best_hinge_of_a_pure_rotation_is_its_centre():
    from knee_model.orthosis import best_hinge_position
    c = np.array([0.012, -0.007])
    ang = -np.linspace(0, 100 * DEG, 21)
    org = np.array([c - np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ c for a in ang])
    h, rms = best_hinge_position(ang, org)
    assert np.allclose(h, c, atol=1e-12) and rms < 1e-12


def test_hinge_at_the_condyle_centre_slides_on_the_four_bar_knee():
    """The project's knee (crossed four-bar, moving instantaneous centre): a hinge at the condyle
    centre must slide by the tibia's translation; the best-fit single axis reduces it."""
    from knee_model.linkage import KneeLinkage
    from knee_model.orthosis import best_hinge_position
    kl = KneeLinkage()
    q = np.linspace(0, 90 * DEG, 31)
    sw = kl.sweep(q)
    ang, org = sw['tibia_angle_rad'], sw['tibia_origin']
    lk = OrthosisLinkage(OrthosisParams())
    sl = np.array([np.linalg.norm(lk.kinematic_sliding(a, o, org[0], ang[0])) for a, o in zip(ang, org)])
    assert sl == pytest.approx(np.linalg.norm(org - org[0], axis=1), abs=1e-12)
    assert sl[-1] > 5e-3                      # not assumed away: ~20 mm at 90 deg with the defaults
    h, rms = best_hinge_position(ang, org, org[0], ang[0])
    best = OrthosisLinkage(OrthosisParams().replace(hinge_offset_anterior_m=float(h[0]),
                                                    hinge_offset_proximal_m=float(h[1])))
    sl_best = np.array([np.linalg.norm(best.kinematic_sliding(a, o, org[0], ang[0])) for a, o in zip(ang, org)])
    assert sl_best.max() < 0.25 * sl.max()
    assert np.sqrt(np.mean(sl_best ** 2)) == pytest.approx(rms, rel=0.05)

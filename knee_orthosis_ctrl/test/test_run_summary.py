"""The one summariser (run_summary.summarise) on series whose answer is known by hand."""
from __future__ import annotations

import numpy as np
import pytest

from knee_orthosis_ctrl.run_summary import fault_episodes, summarise

T = np.round(np.arange(0.0, 3.0, 0.01), 10)


def _series(**cols: np.ndarray) -> dict[str, np.ndarray]:
    n = T.size
    base = {'time_s': T, 'knee_error_deg': np.full(n, 1.0), 'knee_flexion_deg': np.zeros(n),
            'recorded_knee_flexion_deg': np.zeros(n), 'solver_ok': np.ones(n),
            'solve_time_ms': np.full(n, 1.0), 'acl_tension_n': np.full(n, 100.0)}
    base.update(cols)
    return base


def test_peaks_skip_the_start_up_and_invalid_samples() -> None:
    acl = np.full(T.size, 100.0)
    acl[2] = 1483.0                      # start-up transient before the first heel strike
    acl[150] = 9e4                       # a sample the plant reported invalid
    acl[120] = 250.0                     # the real peak, inside a cycle
    valid = np.ones(T.size)
    valid[150] = 0
    s = summarise(_series(acl_tension_n=acl, model_valid=valid), 'healthy',
                  [(0.5, 1.5), (1.5, 2.5)])
    assert s['acl_tension_peak_n'] == 250.0
    assert s['model_validity_violations'] == 1 and s['model_validity_first_s'] == 1.5
    assert s['cycles'] == 2 and s['knee_rmse_deg'] == pytest.approx(1.0)
    assert s['peaks_over'].startswith('full gait cycles')


def test_drift_compares_the_first_five_and_the_last_twenty_cycles() -> None:
    t = np.round(np.arange(0.0, 30.0, 0.01), 10)
    err = np.where(t < 9.0, 1.0, 1.5)            # the last 20 cycles start at 9 s
    cycles = [(float(a), float(a + 1.0)) for a in range(29)]
    s = summarise({'time_s': t, 'knee_error_deg': err, 'knee_flexion_deg': np.zeros(t.size)},
                  'healthy', cycles)
    d = s['drift']
    assert (d['first_cycles'], d['last_cycles']) == (5, 20)
    assert d['knee_rmse_first_cycles_deg'] == pytest.approx(1.0)
    assert d['knee_rmse_last_cycles_deg'] == pytest.approx(1.5)
    assert d['change_deg'] == pytest.approx(0.5)
    assert len(s['knee_rmse_per_cycle_deg']) == 29


def test_fault_episodes_with_start_end_state_and_reason() -> None:
    states = ['normal'] * 10 + ['hold'] * 5 + ['ramp_to_safe'] * 5 + ['normal'] * 5 + ['hold'] * 3
    reasons = [''] * 10 + ['input stale'] * 10 + [''] * 5 + ['qp failed'] * 3
    t = np.arange(len(states)) * 0.01
    eps = fault_episodes(t, states, reasons)
    assert [(e.start_s, e.end_s, e.state, e.reason) for e in eps] == [
        (pytest.approx(0.10), pytest.approx(0.20), 'ramp_to_safe', 'input stale'),
        (pytest.approx(0.25), None, 'hold', 'qp failed')]
    s = summarise({'time_s': t, 'knee_error_deg': np.zeros(t.size),
                   'knee_flexion_deg': np.zeros(t.size)}, 'healthy', [], supervisor_state=states,
                  reasons=reasons)
    assert s['faults_total'] == 2
    assert s['faults'][1]['end_s'] is None
    assert s['faults'][1]['duration_s'] == pytest.approx(0.02)
    assert s['time_in_fault_s'] == pytest.approx(0.12)


def test_load_peaks_in_body_weights_from_the_body_mass() -> None:
    """The quadriceps and contact peaks in body weights: the peak in N over m g (g = 9.80665 m/s^2,
    the standard gravity); the body mass is recorded; without it the keys are null, not made up."""
    g = 9.80665
    contact = np.full(T.size, 100.0)
    contact[120] = 2.5 * 74.0 * g            # 2.5 BW of a 74 kg subject, inside a cycle
    contact[2] = 9.0 * 74.0 * g              # start-up transient: not a peak
    quad = np.full(T.size, 0.8 * 74.0 * g)
    series = _series(contact_force_n=contact, quadriceps_tension_n=quad)
    s = summarise(series, 'healthy', [(0.5, 1.5), (1.5, 2.5)], body_mass_kg=74.0)
    assert s['body_mass_kg'] == 74.0
    assert s['contact_force_peak_bw'] == pytest.approx(2.5, rel=1e-12)
    assert s['quadriceps_tension_peak_bw'] == pytest.approx(0.8, rel=1e-12)
    assert s['contact_force_peak_n'] == pytest.approx(2.5 * 74.0 * g, rel=1e-12)
    bare = summarise(series, 'healthy', [(0.5, 1.5), (1.5, 2.5)])
    assert bare['body_mass_kg'] is None and bare['contact_force_peak_bw'] is None


def test_knee_moment_agreement_against_inverse_dynamics() -> None:
    """The model's net moment per kg, extensor + (-(muscles + passive) / m), against the
    inverse dynamics over the full cycles where both are finite: a constant 0.1 N.m/kg offset is
    an RMSE of 0.1 with r = 1; an orthosis run (no muscles: NaN) or a run without inverse
    dynamics gives null."""
    m = 80.0
    ref = 0.5 * np.sin(2 * np.pi * T)                       # N.m/kg, extensor +
    ref[:10] = np.nan                                        # undefined at the start
    passive = np.full(T.size, 2.0)                           # flexion +
    muscles = -(ref + 0.1) * m - passive                     # the model 0.1 N.m/kg above
    series = _series(knee_moment_nm=muscles, passive_knee_moment_nm=passive,
                     inverse_dynamics_knee_moment_nm_per_kg=ref)
    s = summarise(series, 'healthy', [(0.5, 1.5), (1.5, 2.5)], body_mass_kg=m)
    assert s['knee_moment_rmse_nm_per_kg'] == pytest.approx(0.1, rel=1e-9)
    assert s['knee_moment_r'] == pytest.approx(1.0, abs=1e-12)
    orthosis = dict(series, knee_moment_nm=np.full(T.size, np.nan))
    assert summarise(orthosis, 'orthosis', [(0.5, 1.5)], body_mass_kg=m)[
        'knee_moment_rmse_nm_per_kg'] is None
    # an orthosis run's plant reports its passive knee's moments (muscles 0): the orthosis
    # carries the rest, so there is still nothing to compare
    assert summarise(dict(series, knee_moment_nm=np.zeros(T.size)), 'orthosis', [(0.5, 1.5)],
                     body_mass_kg=m)['knee_moment_rmse_nm_per_kg'] is None
    no_id = {k: v for k, v in series.items() if k != 'inverse_dynamics_knee_moment_nm_per_kg'}
    assert summarise(no_id, 'healthy', [(0.5, 1.5)], body_mass_kg=m)['knee_moment_r'] is None


def test_drive_block_sets_the_motor_against_its_ratings() -> None:
    """The motor's use of the default drive (maxon EC 45 flat 70 W) from torque and speed columns
    whose answer is known by hand: a constant 0.268 N*m (RMS twice the 0.134 N*m continuous
    torque) at 100 rad/s, then 20 % of the time on the torque-speed line at 0.8 of the no-load
    speed (0.338 N*m), all inside the cycles; outside them a start-up spike that must not count."""
    from knee_model.orthosis import OrthosisDrive, OrthosisParams
    p = OrthosisParams()
    drive = OrthosisDrive(p)
    n = T.size
    tau, w = np.full(n, 0.268), np.full(n, 100.0)
    fast = (T >= 1.0) & (T < 1.4)                           # 40 of the 200 samples in the cycles
    w[fast] = 0.8 * p.motor_no_load_speed_rad_s
    tau[fast] = float(drive.motor_torque_limit(w[fast][0]))
    tau[:5], w[:5] = 0.79, 0.0                               # before the first cycle
    volts, amps = drive.motor_voltage_v(tau, w), drive.motor_current_a(tau)
    s = summarise(_series(motor_torque_nm=tau, motor_speed_rad_s=w, motor_voltage_v=volts,
                          motor_current_a=amps, screw_force_n=np.zeros(n)), 'orthosis',
                  [(0.5, 1.5), (1.5, 2.5)], drive=drive)
    inside = (T >= 0.5) & (T <= 2.5)
    rms = float(np.sqrt(np.mean(tau[inside] ** 2)))
    assert s['motor_torque_rms_nm'] == pytest.approx(rms, rel=1e-12)
    assert s['motor_torque_peak_nm'] == pytest.approx(0.338, abs=0.01 * p.motor_peak_torque_nm)
    assert s['motor_power_peak_w'] == pytest.approx(float(np.max(tau[fast] * w[fast])), rel=1e-12)
    # electrical = mechanical + copper loss, so above the mechanical peak
    assert s['motor_electrical_power_peak_w'] > s['motor_power_peak_w']
    assert s['motor_current_peak_a'] == pytest.approx(s['motor_torque_peak_nm'] / p.motor_torque_constant_nm_a)
    d = s['drive']
    assert d['ratios']['continuous_torque'] == pytest.approx(rms / 0.134, rel=1e-12)
    assert d['ratios']['peak_torque'] == pytest.approx(s['motor_torque_peak_nm'] / 0.8, rel=1e-12)
    assert d['ratios']['speed'] == pytest.approx(0.8, rel=1e-12)
    # 40 of the 201 samples in the cycles on the line: 20 %
    assert d['envelope_time_fraction'] == pytest.approx(40 / inside.sum(), abs=1 / inside.sum())
    assert d['binding'] == ['continuous_torque', 'torque_speed_envelope']
    # a healthy run has no drive block
    assert 'drive' not in summarise(_series(), 'healthy', [(0.5, 1.5)])

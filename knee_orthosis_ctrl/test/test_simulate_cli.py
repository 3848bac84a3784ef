"""`knee simulate` through the project's dispatcher: exit codes, one-line errors, the run dir."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from knee_bringup.cli import main


def test_simulate_writes_a_run_and_refuses_to_overwrite(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / 'run'
    rc = main(['simulate', '--mode', 'healthy', '--side', 'right', '--out', str(out),
               '--no-compile'])
    printed = capsys.readouterr().out
    assert rc == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['side'] == 'right' and summary['cycles'] == 2   # right: 0.07, 1.14, 2.22 s
    assert summary['knee_rmse_deg'] <= 1.5 and summary['solver_failures'] == 0
    assert '"knee_rmse_deg"' in printed and str(out) in printed
    rc = main(['simulate', '--mode', 'healthy', '--out', str(out), '--no-compile'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'refusing to overwrite' in err[0]


def test_missing_input_and_bad_params_are_one_line_errors(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    rc = main(['simulate', '--input', str(tmp_path / 'none.c3d'), '--out', str(tmp_path / 'a')])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'none.c3d' in err[0]
    bad = tmp_path / 'p.yaml'
    bad.write_text('controller_node:\n  ros__parameters:\n    rate_hz: 5.0\n')
    rc = main(['simulate', '--params', str(bad), '--out', str(tmp_path / 'b'), '--no-compile'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'rate_hz' in err[0] and 'p.yaml' in err[0]
    assert not (tmp_path / 'b').exists()


def _loading_response_peaks_bw(run: Path) -> list[tuple[float, float]]:
    """(contact, quadriceps) peaks over 0-20 % of each full cycle, in body weights of the
    bundled walk's subject (PROCESSING Bodymass 74 kg)."""
    import csv

    import numpy as np
    body_weight_n = 74.0 * 9.80665
    summary = json.loads((run / 'summary.json').read_text())
    with (run / 'timeseries.csv').open(newline='', encoding='utf-8') as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r['time_s']) for r in rows])
    contact = np.array([float(r['contact_force_n']) for r in rows])
    quad = np.array([float(r['quadriceps_tension_n']) for r in rows])
    out = []
    for a, b in summary['cycle_windows_s']:
        m = (t >= a) & (t < a + 0.2 * (b - a))
        out.append((contact[m].max() / body_weight_n, quad[m].max() / body_weight_n))
    return out


def test_stance_gives_the_plant_the_ground_load(tmp_path: Path) -> None:
    """``--stance``: the plant and the preview get the foot's load at the ankle and the hip's
    motion (offline).  In loading response (0-20 % of the cycle) the knee then carries what
    walking loads it with: tibiofemoral contact 2-3.5 body weights (instrumented implants,
    Kutzner 2010: 2.5-3 BW) and a working quadriceps, where the leg swinging in the air gives
    under 1 BW of contact; the tracking stays within 1.5 deg."""
    air, stance = tmp_path / 'air', tmp_path / 'stance'
    # the reference subject in both (the default is the recording's own: test_run_inputs.py)
    assert main(['simulate', '--mode', 'healthy', '--no-stance', '--reference-subject', '--out',
                 str(air), '--no-compile']) == 0
    assert main(['simulate', '--mode', 'healthy', '--stance', '--reference-subject', '--out',
                 str(stance), '--no-compile']) == 0
    summary = json.loads((stance / 'summary.json').read_text())
    assert summary['exogenous_inputs']['signals'][-3:] == [
        'ankle_force_anterior_n', 'ankle_force_proximal_n', 'ankle_moment_nm']
    assert summary['knee_rmse_deg'] <= 1.5 and summary['commands_out_of_limits'] == 0
    assert 'exogenous_inputs' not in json.loads((air / 'summary.json').read_text())
    for contact_bw, quad_bw in _loading_response_peaks_bw(stance):
        assert 2.0 <= contact_bw <= 3.5 and quad_bw > 0.8
    for contact_bw, _ in _loading_response_peaks_bw(air):
        assert contact_bw < 1.0
    # the peaks in body weights are over the model subject's weight (the reference subject's
    # 80.6 kg with --reference-subject)
    assert summary['body_mass_kg'] == pytest.approx(80.6)
    assert summary['contact_force_peak_bw'] == pytest.approx(
        summary['contact_force_peak_n'] / (80.6 * 9.80665), rel=1e-12)
    # the model's knee moment (muscles + passive tissue, per kg) against the recording's inverse
    # dynamics over the full cycles, the plant's loads being their means over each control
    # period: measured RMSE 0.104 N.m/kg, r 0.93 (0.163 / 0.81 sampled at each period's end;
    # issue 9 asks 0.05 / 0.12 N.m/kg; the open-loop consistency with Plug-in Gait's shank
    # meets it, knee_model/test/test_ground_loads.py; docs/model.md says where the closed loop
    # differs)
    assert summary['knee_moment_rmse_nm_per_kg'] <= 0.13 and summary['knee_moment_r'] >= 0.90
    # without the ground loads the run has no inverse dynamics to compare with: null, not made up
    assert json.loads((air / 'summary.json').read_text())['knee_moment_rmse_nm_per_kg'] is None


@pytest.fixture(scope='module')
def weak_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The weak patient (quadriceps_strength 0.1) on the bundled walk with the ground loads:
    alone (healthy mode: the controller commands the muscle) and in assist mode (the muscle
    follows the recorded angle by itself, the orthosis's controller supplies the rest)."""
    base = tmp_path_factory.mktemp('weak')
    params = base / 'weak.yaml'
    params.write_text('model_node:\n  ros__parameters:\n    quadriceps_strength: 0.1\n')
    runs = {}
    for mode in ('healthy', 'assist'):
        runs[mode] = base / mode
        assert main(['simulate', '--mode', mode, '--stance', '--reference-subject', '--params',
                     str(params), '--out', str(runs[mode]), '--no-compile']) == 0
    return runs


def _series(run: Path) -> tuple[dict, object]:
    import numpy as np
    summary = json.loads((run / 'summary.json').read_text())
    return summary, np.genfromtxt(run / 'timeseries.csv', delimiter=',', names=True, dtype=None,
                                  encoding=None)


def test_a_weak_quadriceps_lets_the_knee_sag_in_loading_response(weak_runs) -> None:
    """``quadriceps_strength`` (the patient): the quadriceps gives at most that fraction of its
    healthy maximum (6000 N for the reference subject).  Walking asks about 830 N (0.14 of it)
    of the reference subject's quadriceps in loading response, so at 0.1 (600 N) the muscle
    saturates as the body's weight comes on and the knee sags into flexion there (measured: at
    most 24.7 and 7.1 deg more flexion than recorded, at 22 and 18 % of the cycles), while the rest,
    which asks less, is tracked as before (within 0.5 deg)."""
    import numpy as np
    summary, data = _series(weak_runs['healthy'])
    assert summary['quadriceps_strength'] == 0.1 and summary['commands_out_of_limits'] == 0
    t, err, quad = data['time_s'], data['knee_error_deg'], data['quadriceps_tension_n']
    assert quad.max() <= 600.0 + 5.0          # the limit, within the force smoothing (5 N)
    for a, b in summary['cycle_windows_s']:
        early = (t >= a) & (t < a + 0.3 * (b - a))
        late = (t >= a + 0.35 * (b - a)) & (t < b)
        assert err[early].max() >= 3.0, err[early].max()          # sags into flexion
        assert quad[early].max() >= 590.0                          # at its limit
        assert np.abs(err[late]).max() <= 0.5


def test_the_orthosis_carries_what_the_weak_quadriceps_cannot(weak_runs) -> None:
    """Assist mode (issue 9 section 2): the same weak patient in the orthosis.  The patient's
    muscle still gives no more than its 600 N, reaching it in loading response by itself
    (nobody commands it), and the orthosis's controller, which knows the patient's strength,
    supplies the rest: the sag in loading response (0-30 % of the cycles) shrinks to at most
    half of the weak knee's alone (measured 24.7 -> 1.1 deg and 7.1 -> 0.4 deg, RMSE 5.07 ->
    1.08 deg), the ACL and the tibiofemoral contact come down from the collapsing knee's (2.4 kN,
    7.3 BW) to 0.62 kN and 1.7 BW (the orthosis carries part of the knee's moment), with no
    command out of the drive's limits."""
    import numpy as np
    alone, d_alone = _series(weak_runs['healthy'])
    helped, d_help = _series(weak_runs['assist'])
    assert helped['mode'] == 'assist' and helped['quadriceps_strength'] == 0.1
    assert helped['commands_out_of_limits'] == 0 and helped['solver_failures'] == 0
    assert d_help['quadriceps_tension_n'].max() <= 600.0 + 5.0
    assert d_help['quadriceps_tension_n'].max() >= 590.0                  # the patient's muscle works
    t = d_help['time_s']
    for a, b in helped['cycle_windows_s']:
        early = (t >= a) & (t < a + 0.3 * (b - a))
        sag_alone = d_alone['knee_error_deg'][(d_alone['time_s'] >= a) & (d_alone['time_s'] < a + 0.3 * (b - a))]
        assert d_help['knee_error_deg'][early].max() <= 0.5 * sag_alone.max()
    assert helped['knee_rmse_deg'] < 0.75 * alone['knee_rmse_deg']
    assert helped['acl_tension_peak_n'] < 0.5 * alone['acl_tension_peak_n']
    assert 1.0 <= helped['contact_force_peak_bw'] <= 3.5 < alone['contact_force_peak_bw']
    # the orthosis works for it: its motor against the drive's ratings, in the summary
    assert helped['drive']['ratios']['peak_torque'] <= 1.0 and helped['motor_torque_rms_nm'] > 0.1
    assert np.isfinite(d_help['screw_force_n']).all()
    # knee report reads the assist run: its drive section names the binding limit
    assert main(['report', str(weak_runs['assist']), '--no-animation']) == 0
    text = (weak_runs['assist'] / 'report' / 'report.md').read_text()
    assert '## The drive' in text and 'assist mode' in text
    assert ('continuous torque' in text) == ('continuous_torque' in helped['drive']['binding'])

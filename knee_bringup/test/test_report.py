"""`knee report` on real simulated runs of the bundled walking recording (healthy and orthosis).

The runs come from ``knee_orthosis_ctrl.closed_loop.simulate`` (mocap reader -> MPC -> plant, the
same core as ``knee simulate``); the report is made through the real command line.  Numbers are
checked against the run's own files, the producer's summary and published gait data.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from knee_bringup.export import read_mot
from knee_bringup.metrics import NORMATIVE_KNEE_FLEXION_DEG, NORMATIVE_KNEE_FLEXION_PCT
from knee_bringup.runfiles import SUMMARY_KEYS, load_run
from knee_orthosis_ctrl.closed_loop import simulate

BUNDLED_C3D = (Path(__file__).resolve().parents[2] / 'knee_mocap' / 'knee_mocap' / 'data'
               / 'PiG_Motion3_FF.c3d')
SIDE = 'right'
FRAMES = 12


@pytest.fixture(scope='module')
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp('runs')
    out = {}
    for mode in ('healthy', 'orthosis'):
        out[mode] = base / mode
        # compile=False: the same closed loop without the one-off C code generation of the MPC
        simulate(mode, BUNDLED_C3D, out[mode], SIDE, compile=False)
    return out


def _knee(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'report', *args],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, 'MPLBACKEND': 'Agg'})


@pytest.fixture(scope='module')
def report(runs: dict[str, Path]) -> Path:
    out = runs['orthosis'].parent / 'report_orthosis'
    res = _knee(str(runs['orthosis']), '--compare', str(runs['healthy']), '--out', str(out),
                '--frames', str(FRAMES))
    assert res.returncode == 0, res.stderr
    # the first line names both knee errors, as knee launch, knee demo and summary.json do
    first = res.stdout.splitlines()[0]
    assert 'knee RMSE vs tracked reference' in first and 'knee RMSE vs recording' in first
    assert 'knee report' in res.stderr  # the progress bar goes to stderr
    return out


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline='') as fh:
        return list(csv.DictReader(fh))


def _timeseries(run_dir: Path) -> dict[str, np.ndarray]:
    rows = _csv(run_dir / 'timeseries.csv')
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]
            if k not in ('supervisor_state', 'binding', 'supervisor_reason')}  # text columns


def _right_cycles(run_dir: Path, t: np.ndarray) -> list[tuple[float, float]]:
    hs = sorted(float(r['time_s']) for r in _csv(run_dir / 'events.csv')
                if r['side'] == SIDE and r['event'] == 'heel_strike')
    return [(a, b) for a, b in zip(hs[:-1], hs[1:]) if a >= t[0] and b <= t[-1]]


def test_report_writes_every_file(report: Path) -> None:
    for name in ('summary.json', 'report.md', 'cycles.csv', 'normalised.csv',
                 'knee_angles_simulated.mot', 'knee_angles_measured.mot', 'report_knee_time.png',
                 'report_knee_cycle.png', 'report_loads.png', 'animation.gif'):
        assert (report / name).is_file() and (report / name).stat().st_size > 0, name


def test_summary_keeps_the_run_keys_and_adds_per_cycle_numbers(runs, report: Path) -> None:
    original = json.loads((runs['orthosis'] / 'summary.json').read_text())
    augmented = json.loads((report / 'summary.json').read_text())
    for key, value in original.items():
        assert augmented[key] == value, key
    assert set(SUMMARY_KEYS) <= set(augmented)
    n = augmented['report_cycle_count']
    # the bundled walk holds three right heel strikes: two full cycles
    assert n == 2 and augmented['report_cycles_from_events'] is True
    assert len(augmented['cycle_knee_rmse_vs_recording_deg']) == n
    # stride time of adult walking 1.0-1.25 s (ANCHORS.md, Gait)
    assert all(1.0 <= d <= 1.25 for d in augmented['cycle_duration_s'])
    # the tracking error over the gait cycles, recomputed from timeseries.csv and events.csv,
    # agrees with the producer's knee_rmse_deg (same samples, same reference; CSV rounding only)
    assert augmented['report_knee_rmse_deg'] == pytest.approx(
        original['knee_rmse_deg'], abs=1e-4)
    assert augmented['report_knee_max_abs_error_deg'] == pytest.approx(
        original['knee_max_abs_error_deg'], abs=1e-4)
    # and the error against the recording, the producer's knee_rmse_vs_recording_deg
    assert augmented['report_knee_rmse_vs_recording_deg'] == pytest.approx(
        original['knee_rmse_vs_recording_deg'], abs=1e-4)
    # against the measured angle (the recording, before the orthosis's 0-90° range of motion)
    # the error can only be larger where the reference was clipped
    assert augmented['report_measured_column'] == 'recorded_knee_flexion_deg'
    assert (augmented['report_knee_rmse_vs_recording_deg']
            >= augmented['report_knee_rmse_deg'] - 0.01)
    # the whole run includes the samples before the first heel strike: never a smaller peak
    assert augmented['report_run_knee_max_abs_error_vs_recording_deg'] >= (
        augmented['report_knee_max_abs_error_vs_recording_deg'] - 1e-9)
    assert augmented['compare_mode'] == 'healthy'


def test_cycle_table_matches_an_independent_recomputation(runs, report: Path) -> None:
    ts = _timeseries(runs['orthosis'])
    t = ts['time_s']
    err = ts['knee_flexion_deg'] - ts['recorded_knee_flexion_deg']
    rows = _csv(report / 'cycles.csv')
    cycles = _right_cycles(runs['orthosis'], t)
    assert len(rows) == len(cycles)
    for row, (t0, t1) in zip(rows, cycles):
        sel = (t >= t0) & (t < t1)
        assert float(row['t0_s']) == pytest.approx(t0, abs=1e-3)
        assert float(row['knee_rmse_deg']) == pytest.approx(np.sqrt(np.mean(err[sel] ** 2)),
                                                            abs=1e-3)
        assert float(row['knee_peak_abs_error_deg']) == pytest.approx(np.abs(err[sel]).max(),
                                                                      abs=1e-3)
        assert float(row['screw_force_n_peak']) == pytest.approx(
            np.abs(ts['screw_force_n'][sel]).max(), rel=1e-4, abs=1e-3)
    # the run's peaks are taken over its full gait cycles: the largest per-cycle peak is the
    # run's peak (to the table's 4 decimals)
    summary = json.loads((runs['orthosis'] / 'summary.json').read_text())
    for col, key in (('screw_force_n_peak', 'screw_force_peak_n'),
                     ('acl_tension_n_peak', 'acl_tension_peak_n')):
        assert max(float(r[col]) for r in rows) == pytest.approx(summary[key], abs=1e-4)


def test_normalised_measured_curve_is_normal_walking(report: Path) -> None:
    rows = _csv(report / 'normalised.csv')
    pct = np.array([float(r['percent_cycle']) for r in rows])
    meas = np.array([float(r['recorded_knee_flexion_deg_mean']) for r in rows])
    sim = np.array([float(r['knee_flexion_deg_mean']) for r in rows])
    assert pct[0] == 0.0 and pct[-1] == 100.0 and len(pct) == 101
    at = np.interp(NORMATIVE_KNEE_FLEXION_PCT, pct, meas)
    # one subject vs a group mean (Schwartz 2008): within 10° RMS; swing peak at 65-78 %
    assert np.sqrt(np.mean((at - np.array(NORMATIVE_KNEE_FLEXION_DEG)) ** 2)) < 10.0
    assert 65.0 <= pct[np.argmax(meas)] <= 78.0
    # the simulated knee follows the measured one (bounded by the run's worst error)
    summary = json.loads((report / 'summary.json').read_text())
    assert np.abs(sim - meas).max() <= summary['report_knee_max_abs_error_vs_recording_deg'] + 0.5


def test_mot_is_the_knee_angle_with_opensim_sign(runs, report: Path) -> None:
    ts = _timeseries(runs['orthosis'])
    for name, col in (('knee_angles_simulated.mot', 'knee_flexion_deg'),
                      ('knee_angles_measured.mot', 'recorded_knee_flexion_deg')):
        header, cols = read_mot(report / name)
        assert header['nRows'] == str(ts['time_s'].size) and header['inDegrees'] == 'yes'
        np.testing.assert_allclose(cols['time'], ts['time_s'], atol=1e-7)
        np.testing.assert_allclose(cols['knee_angle_r'], -ts[col], atol=1e-6)


def _colour_pixels(path: Path, rgb: tuple[int, int, int], tol: float = 30.0) -> int:
    img = np.asarray(Image.open(path).convert('RGB'), dtype=float)
    return int((np.linalg.norm(img - np.array(rgb), axis=2) < tol).sum())


def test_figures_show_measured_blue_and_simulated_red(report: Path) -> None:
    blue, red, purple, green = (31, 119, 180), (214, 39, 40), (148, 103, 189), (44, 160, 44)
    for name in ('report_knee_time.png', 'report_knee_cycle.png'):
        with Image.open(report / name) as img:
            assert img.size[0] >= 800 and img.size[1] >= 500
        assert _colour_pixels(report / name, blue) > 200, name  # partly under the others
        assert _colour_pixels(report / name, red) > 300, name
    # loads: orthosis (purple) and, with --compare, healthy (green) curves
    assert _colour_pixels(report / 'report_loads.png', purple) > 500
    assert _colour_pixels(report / 'report_loads.png', green) > 200


def test_animation_has_the_requested_frames_and_moves(report: Path) -> None:
    with Image.open(report / 'animation.gif') as gif:
        assert gif.n_frames == FRAMES
        gif.seek(0)
        first = np.asarray(gif.convert('RGB'), dtype=float)
        gif.seek(FRAMES // 2)
        mid = np.asarray(gif.convert('RGB'), dtype=float)
    assert np.abs(first - mid).mean() > 0.5  # the linkage moved between the frames


def test_report_md_quotes_the_numbers_and_links_existing_files(report: Path) -> None:
    text = (report / 'report.md').read_text()
    summary = json.loads((report / 'summary.json').read_text())
    # both knee errors, each under its one name (metrics.KNEE_ERROR_ROWS)
    assert (f"knee RMSE vs tracked reference (summary.json `knee_rmse_deg`), over the gait cycles"
            f" | {summary['report_knee_rmse_deg']:.2f}°") in text
    assert (f"knee RMSE vs recording (`knee_rmse_vs_recording_deg`), over the gait cycles"
            f" | {summary['report_knee_rmse_vs_recording_deg']:.2f}°") in text
    for r in summary['cycle_knee_rmse_vs_recording_deg']:
        assert f'{r:.2f}' in text
    for link in ('report_knee_time.png', 'report_knee_cycle.png', 'report_loads.png',
                 'animation.gif'):
        assert f']({link})' in text


def test_existing_output_is_refused(runs, report: Path) -> None:
    before = (report / 'summary.json').read_text()
    res = _knee(str(runs['orthosis']), '--out', str(report), '--no-animation')
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].endswith(
        'exists and is not empty (choose another --out)')
    assert (report / 'summary.json').read_text() == before


def test_bad_options_are_refused_before_anything_is_written(runs) -> None:
    out = runs['healthy'].parent / 'report_bad_cycle'
    res = _knee(str(runs['healthy']), '--out', str(out), '--cycle', '5')
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].endswith(
        '--cycle: 5, the run has 2 cycle(s) (0..1)')
    assert not out.exists()
    res = _knee(str(runs['healthy']), '--out', str(out), '--params', str(out.parent / 'no.yaml'))
    assert res.returncode == 2
    assert 'no.yaml' in res.stderr.strip().splitlines()[-1]
    assert not out.exists()


def test_healthy_run_alone_reports_without_orthosis_loads(runs) -> None:
    out = runs['healthy'].parent / 'report_healthy'
    res = _knee(str(runs['healthy']), '--out', str(out), '--no-animation')
    assert res.returncode == 0, res.stderr
    run = load_run(runs['healthy'])
    rows = _csv(out / 'cycles.csv')
    assert 'acl_tension_n_peak' in rows[0] and 'screw_force_n_peak' not in rows[0]
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['mode'] == 'healthy' and 'compare_run' not in summary
    assert summary['report_knee_rmse_deg'] == pytest.approx(
        run.summary['knee_rmse_deg'], abs=1e-4)
    # the healthy model's range (−10..120°) clips nothing of this walk: measured = reference
    assert summary['report_knee_rmse_vs_recording_deg'] == pytest.approx(
        summary['report_knee_rmse_deg'], abs=1e-6)
    assert not (out / 'animation.gif').exists()
    # no ground loads, no inverse dynamics: no knee-moment figure, and the report says nothing of it
    assert not (out / 'report_knee_moment.png').exists()
    assert 'Knee moment' not in (out / 'report.md').read_text()


def test_stance_run_reports_the_knee_moment_against_inverse_dynamics(runs) -> None:
    """A healthy run with the ground loads: the report draws the plant's knee moment against the
    recording's inverse dynamics over the cycle and quotes the summary's agreement.  The inverse
    dynamics' curve is walking's (an extensor peak of 0.3-1.0 N*m/kg in loading response, 0-25 %:
    Vicon's LKneeMoment of this walk peaks at +0.63 at 11 %), the model's follows it (r >= 0.9
    between the mean curves)."""
    stance = runs['healthy'].parent / 'healthy_stance'
    simulate('healthy', BUNDLED_C3D, stance, SIDE, compile=False, stance=True)
    out = stance.parent / 'report_healthy_stance'
    res = _knee(str(stance), '--out', str(out), '--no-animation')
    assert res.returncode == 0, res.stderr
    assert (out / 'report_knee_moment.png').stat().st_size > 0
    rows = _csv(out / 'normalised.csv')
    pct = np.array([float(r['percent_cycle']) for r in rows])
    model = np.array([float(r['model_knee_moment_nm_per_kg_mean']) for r in rows])
    ident = np.array([float(r['inverse_dynamics_knee_moment_nm_per_kg_mean']) for r in rows])
    early = pct <= 25.0
    assert 0.3 <= ident[early].max() <= 1.0
    assert np.corrcoef(model, ident)[0, 1] >= 0.9
    summary = json.loads((stance / 'summary.json').read_text())
    text = (out / 'report.md').read_text()
    assert f"RMSE {summary['knee_moment_rmse_nm_per_kg']:.3f} N·m/kg" in text
    assert f"r {summary['knee_moment_r']:.2f}" in text
    # the loads table gives the quadriceps and the contact in body weights too (mean cycle peak
    # over the model subject's weight, the reference subject's 80.6 kg here): a contact peak of
    # 2-3.5 BW, as instrumented implants measure in walking (Kutzner 2010: 2.5-3 BW; measured
    # 2.46 BW, the mean of the right knee's two cycles)
    peaks = _csv(out / 'cycles.csv')
    weight_n = summary['body_mass_kg'] * 9.80665
    for column, label in (('contact_force_n', 'tibiofemoral contact force'),
                          ('quadriceps_tension_n', 'quadriceps tension')):
        bw = np.mean([float(r[f'{column}_peak']) for r in peaks]) / weight_n
        row = next(line for line in text.splitlines() if line.startswith(f'| {label} |'))
        assert f'({bw:.2f} BW)' in row, row
        if column == 'contact_force_n':
            assert 2.0 <= bw <= 3.5
    assert 'BW' not in next(line for line in text.splitlines() if line.startswith('| ACL tension |'))


def test_figures_say_what_they_draw(runs) -> None:
    """Legends name the event lines and the shaded windows; '± SD' (and its band) only with two
    or more cycles; the normative curve says it has no SD; load axes carry the sign convention."""
    import dataclasses

    from matplotlib.collections import PolyCollection

    from knee_bringup.metrics import NormalisedCycles, analyse_run
    from knee_bringup.plots import (NORMATIVE_LABEL, knee_cycle_figure, knee_time_figure,
                                    loads_figure)

    def legend(ax) -> list[str]:
        return [t.get_text() for t in ax.get_legend().get_texts()]

    def bands(ax) -> int:
        return sum(isinstance(c, PolyCollection) for c in ax.collections)

    analysis = analyse_run(load_run(runs['orthosis']))
    texts = legend(knee_time_figure(analysis).axes[0])
    assert 'full gait cycle (every other one shaded)' in texts
    assert f'{SIDE} heel strike' in texts
    ax = knee_cycle_figure(analysis).axes[0]
    assert 'measured, mean ± SD (n = 2)' in legend(ax) and NORMATIVE_LABEL in legend(ax)
    assert bands(ax) == 2                                   # measured and simulated
    one = dataclasses.replace(analysis, normalised={
        k: NormalisedCycles(v.percent, v.cycles[:1]) for k, v in analysis.normalised.items()})
    ax = knee_cycle_figure(one).axes[0]
    assert 'measured (1 cycle)' in legend(ax)
    assert not any('SD (n' in t for t in legend(ax)) and bands(ax) == 0
    fig = loads_figure([one])
    assert fig.get_suptitle().endswith('(one cycle)')
    labels = {a.get_title(): a.get_ylabel() for a in fig.axes if a.get_visible()}
    assert labels['ball-screw axial force'] == 'N, + = lengthening the screw'
    assert labels['motor torque'] == 'N·m, + = lengthening the screw'
    assert labels['ACL tension'] == 'N, tension ≥ 0'
    assert loads_figure([analysis]).get_suptitle().endswith('(mean ± SD over cycles)')


def test_demo_table_names_both_knee_errors_as_summary_json(runs) -> None:
    """knee demo prints the run's two knee errors under the labels knee launch and knee report
    use, with summary.json's numbers (issue 11: the demo said 1.06 deg where the report said
    1.96 for the same run, one against the tracked reference, one against the recording)."""
    from knee_bringup.demo import format_summary
    summaries = {m: json.loads((runs[m] / 'summary.json').read_text())
                 for m in ('healthy', 'orthosis')}
    import re
    rows = {m.group(1): m.group(2).split() for m in
            (re.match(r'(\S.*?)\s{2,}(\S.*)$', line) for line in
             format_summary(summaries).splitlines()[1:]) if m}
    for label, key in (('knee RMSE vs tracked reference [deg]', 'knee_rmse_deg'),
                       ('knee RMSE vs recording [deg]', 'knee_rmse_vs_recording_deg'),
                       ('knee peak |error| vs tracked reference [deg]', 'knee_max_abs_error_deg')):
        assert rows[label] == [f"{summaries[m][key]:.2f}" for m in ('healthy', 'orthosis')], label


def test_orthosis_report_sets_the_drive_against_the_design(runs, report: Path) -> None:
    """The drive section of an orthosis run: the motor's RMS torque, recomputed here from
    timeseries.csv over the right knee's full cycles, against the default motor's 0.134 N*m
    continuous torque (maxon EC 45 flat 70 W); the winding current is torque / k_t and, driving
    below the no-load speed, the terminal voltage stays within the 24 V supply; the figure is
    drawn and linked, and the binding limits named are those of summary.json."""
    from knee_model.orthosis import OrthosisParams
    p = OrthosisParams()
    ts = _timeseries(runs['orthosis'])
    t = ts['time_s']
    inside = np.zeros(t.size, bool)
    for a, b in _right_cycles(runs['orthosis'], t):
        inside |= (t >= a) & (t <= b)
    tau, w = ts['motor_torque_nm'], ts['motor_speed_rad_s']
    rms = float(np.sqrt(np.mean(tau[inside] ** 2)))
    summary = json.loads((report / 'summary.json').read_text())
    assert summary['motor_torque_rms_nm'] == pytest.approx(rms, rel=1e-6)
    assert ts['motor_current_a'] == pytest.approx(tau / p.motor_torque_constant_nm_a, rel=1e-6, abs=1e-6)
    driving = (tau * w > 0) & (np.abs(w) < p.motor_no_load_speed_rad_s)
    assert np.max(ts['motor_voltage_v'][driving]) <= p.motor_torque_constant_nm_a * p.motor_no_load_speed_rad_s * 1.001
    text = (report / 'report.md').read_text()
    row = next(line for line in text.splitlines() if line.startswith('| motor RMS torque |'))
    assert f'{rms:.3f} N·m' in row and f'{100 * rms / 0.134:.0f} %' in row, row
    assert (report / 'report_drive.png').stat().st_size > 0 and '](report_drive.png)' in text
    binding = summary['drive']['binding']
    if binding:
        assert 'the limits that bind are' in text
    else:
        assert 'No drive limit binds' in text
    assert ('continuous_torque' in binding) == (rms >= 0.134)

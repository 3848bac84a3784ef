"""`knee launch --subject`: the subject file personalises the plant AND the MPC's prediction model
(one model for both, as in `knee simulate --subject`), with explicit `--params` model_node fields
winning; the launched graph then equals the offline loop with the same subject.

Real files: the subject is made by `knee subject` from the bundled static trial; the graph runs on
real DDS (ROS_DOMAIN_ID from the environment) in lock-step fast mode.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from knee_bringup.cli import main
from knee_bringup.launcher import add_arguments, bundled_input, commands, make_plan, \
    write_model_params
from knee_model.params import load_knee_params
from knee_model.subject import load_subject
from knee_orthosis_ctrl.closed_loop import simulate

STATIC = bundled_input().with_name('PiG_Calibration3_FF.c3d')
#: issue 5 section 4's bound for graph against simulate, deg RMSE
MAX_RMSE_DEG = 0.5


@pytest.fixture(scope='module')
def subject_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('subject') / 'subject.yaml'
    assert main(['subject', str(STATIC), '--out', str(out)]) == 0
    return out


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(argv)


def _column(path: Path, name: str) -> np.ndarray:
    with path.open(newline='', encoding='utf-8') as fh:
        return np.array([float(r[name]) for r in csv.DictReader(fh)])


def test_model_params_personalise_both_nodes_and_params_win(subject_file: Path,
                                                            tmp_path: Path) -> None:
    user = tmp_path / 'user.yaml'
    user.write_text(yaml.safe_dump({'model_node': {'ros__parameters': {'body_mass_kg': 55.0}}}))
    plan = make_plan(_args(['--subject', str(subject_file), '--params', str(user), '--side',
                            'left', '--out', str(tmp_path / 'run')]))
    plan.out_dir.mkdir(parents=True)
    path = write_model_params(plan)
    assert path == plan.model_params_file
    knee = load_knee_params(path)
    subject = load_subject(subject_file)
    assert knee.body_mass_kg == 55.0                          # the explicit --params field wins
    assert knee.femur_length_m == pytest.approx(subject.left.thigh_length_m, abs=1e-12)
    assert knee.tibia_length_m == pytest.approx(subject.left.shank_length_m, abs=1e-12)
    argv = commands(plan, path)
    assert argv['model'][argv['model'].index(str(path)) - 1] == '--params-file'
    assert f'model_params_file:={path}' in argv['controller']
    # the reference subject and no model_node fields: the package defaults serve, no file
    plain = make_plan(_args(['--reference-subject', '--out', str(tmp_path / 'plain')]))
    assert plain.subject is None and write_model_params(plain) is None
    # by default the recording's own subject, written into the run directory when it starts
    own = make_plan(_args(['--out', str(tmp_path / 'own')]))
    assert own.subject == tmp_path / 'own' / 'subject.yaml' and own.own_subject is not None
    assert own.own_subject.body_mass_kg == pytest.approx(74.0) and own.stance


def test_bad_subject_file_is_refused_before_anything_starts(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('subject: {name: x}\n')
    with pytest.raises(ValueError, match='bad.yaml'):
        make_plan(_args(['--subject', str(bad), '--out', str(tmp_path / 'run')]))
    assert not (tmp_path / 'run').exists()


def test_launched_subject_run_equals_simulate_with_the_subject(subject_file: Path,
                                                               tmp_path: Path) -> None:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    proc = subprocess.run(
        [sys.executable, '-m', 'knee_bringup.launcher', '--mode', 'healthy', '--side', 'left',
         '--subject', str(subject_file), '--no-stance', '--out', str(tmp_path / 'launch')],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    summary = json.loads((tmp_path / 'launch' / 'summary.json').read_text())
    assert summary['subject'] == {'name': load_subject(subject_file).name,
                                  'file': str(subject_file.absolute()), 'origin': 'file'}
    simulate('healthy', bundled_input(), tmp_path / 'sim', side='left', subject=subject_file)
    simulate('healthy', bundled_input(), tmp_path / 'sim_default', side='left')
    q_graph = _column(tmp_path / 'launch' / 'timeseries.csv', 'knee_flexion_deg')
    q_sim = _column(tmp_path / 'sim' / 'timeseries.csv', 'knee_flexion_deg')
    n = min(q_graph.size, q_sim.size)
    assert n >= 290
    assert np.sqrt(np.mean((q_graph[:n] - q_sim[:n]) ** 2)) < MAX_RMSE_DEG
    # the subject's knee, not the default one: the quadriceps force that drives the subject's
    # shank differs from the default subject's; the graph's matches the subject's simulate
    f_graph = _column(tmp_path / 'launch' / 'timeseries.csv', 'quadriceps_tension_n')[:n]
    f_sim = _column(tmp_path / 'sim' / 'timeseries.csv', 'quadriceps_tension_n')[:n]
    f_def = _column(tmp_path / 'sim_default' / 'timeseries.csv', 'quadriceps_tension_n')[:n]
    gap_subject = np.sqrt(np.mean((f_graph - f_sim) ** 2))
    gap_default = np.sqrt(np.mean((f_graph - f_def) ** 2))
    assert gap_subject < 0.2 * gap_default, (gap_subject, gap_default)

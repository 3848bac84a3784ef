"""Executors and the result store: a Dask LocalCluster gives the same results as the local
process pool; an interrupted study (Ctrl-C of `knee fit`, a killed worker) keeps every finished
evaluation and resumes from them.  Real evaluations (full orthosis-mode simulation) of the
bundled Vicon walk, one cycle of the left leg, to keep the suite fast."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml

from knee_bringup.fitting.design import load_design_space
from knee_bringup.fitting.evaluate import EvalContext, load_gait_cases
from knee_bringup.fitting.executor import ResultStore, Runner
from knee_bringup.fitting.study import sample_designs
from knee_bringup.fitting.subject import subject_from_static, write_subject
from knee_mocap.recording import load_recording

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / 'knee_mocap' / 'knee_mocap' / 'data'
KNEE = [sys.executable, '-m', 'knee_bringup.cli']
SPACE = {
    'study': 'executor_check', 'motors': ['flat_70w', 'osl_class'],
    'free': {'hinge_offset_anterior_m': [-0.015, 0.015], 'screw_lead_m': [0.006, 0.012],
             'thigh_strap_width_m': [0.03, 0.08]},
    'objective': 'strap_pressure_peak_kpa',
    'constraints': {'knee_rmse_deg': {'max': 6.0}},
    'sampling': {'method': 'sobol', 'samples': 4, 'seed': 2},
    'optimisation': {'method': 'COBYQA', 'max_evaluations': 3},
}


@pytest.fixture(scope='module')
def subject():
    return subject_from_static(load_recording(DATA / 'PiG_Calibration3_FF.c3d'))


@pytest.fixture(scope='module')
def context(subject):
    cases = load_gait_cases([DATA / 'PiG_Motion3_FF.c3d'], subject, sides=['left'], max_cycles=1)
    return EvalContext(subject=subject, cases=tuple(cases), mode='full')


@pytest.fixture
def space(tmp_path):
    p = tmp_path / 'space.yaml'
    p.write_text(yaml.safe_dump(SPACE), encoding='utf-8')
    return load_design_space(p)


def _strip(results):
    return [{k: v for k, v in r.items() if k != 'eval_time_s'} for r in results]


def test_dask_local_cluster_and_process_pool_give_identical_results(subject, tmp_path):
    """`knee fit --scheduler ADDRESS` on a LocalCluster vs the local process pool (Runner)."""
    from distributed import LocalCluster

    from knee_bringup.fitting.evaluate import make_context
    from knee_bringup.fitting.subject import load_subject

    subject_file = write_subject(subject, tmp_path / 'subject.yaml')
    out = tmp_path / 'dask'
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        cmd = _fit_cmd(tmp_path, out, subject_file, ['--scheduler', cluster.scheduler_address,
                                                     '--max-evaluations', '0'])
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert 'on dask (tcp://' in r.stdout
    subj = load_subject(subject_file)
    cases = load_gait_cases([DATA / 'PiG_Motion3_FF.c3d'], subj, sides=['left'], max_cycles=1)
    ctx = make_context(subj, cases, 'full')
    space = load_design_space(tmp_path / 'designs.yaml')
    designs = sample_designs(space)
    with Runner(ctx, ResultStore(tmp_path / 'pool'), workers=2, progress=False) as runner:
        pool = runner.evaluate(designs)
        assert runner.evaluated == len(designs) and runner.executor_name.startswith('process pool')
    assert any(r['feasible'] for r in pool) and all(r['metrics'] for r in pool)
    dask = {p.stem: json.loads(p.read_text()) for p in (out / 'evaluations').glob('*.json')}
    # the same keys, and bit-identical metrics and verdicts
    assert set(dask) == {r['key'] for r in pool}
    for r in pool:
        assert _strip([dask[r['key']]])[0] | {'name': r['name']} == _strip([r])[0]


def test_store_reuses_results_and_keys_follow_the_inputs(context, space, tmp_path, subject):
    designs = sample_designs(space)[:2]
    store = ResultStore(tmp_path / 's')
    with Runner(context, store, workers=1, progress=False) as runner:
        first = runner.evaluate(designs)
    with Runner(context, store, workers=1, progress=False) as runner:
        again = runner.evaluate(designs)
        assert runner.evaluated == 0 and runner.reused == 2
    assert again == first
    # another subject, another mode or another input changes the key
    other = EvalContext(subject=subject.__class__(**{**subject.__dict__, 'body_mass_kg': 90.0}),
                        cases=context.cases, mode='full')
    kin = EvalContext(subject=subject, cases=context.cases, mode='kinematic')
    with Runner(context, store, progress=False) as a, Runner(other, store, progress=False) as b, \
            Runner(kin, store, progress=False) as c:
        assert len({a.key(designs[0]), b.key(designs[0]), c.key(designs[0])}) == 3
    # a torn (partial) file is not a result: evaluated again
    k = first[0]['key']
    store.path(k).write_text('{"key": "', encoding='utf-8')
    assert store.get(k) is None


def _fit_cmd(tmp_path, out, subject_file, extra=()):
    designs = tmp_path / 'designs.yaml'
    if not designs.exists():
        designs.write_text(yaml.safe_dump(SPACE), encoding='utf-8')
    return KNEE + ['fit', '--subject', str(subject_file), '--input', str(DATA / 'PiG_Motion3_FF.c3d'),
                   '--designs', str(designs), '--out', str(out), '--side', 'left',
                   '--max-cycles', '1', '--no-progress', *extra]


def _wait_for(pred, timeout):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_ctrl_c_keeps_finished_evaluations_and_the_rerun_resumes(subject, tmp_path):
    subject_file = write_subject(subject, tmp_path / 'subject.yaml')
    out = tmp_path / 'study'
    env = {**os.environ, 'PYTHONUNBUFFERED': '1'}
    cmd = _fit_cmd(tmp_path, out, subject_file, ['--workers', '1', '--max-evaluations', '1'])
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store = out / 'evaluations'
    try:
        assert _wait_for(lambda: len(list(store.glob('*.json'))) >= 2, 120)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert 'interrupted' in err
    kept = {p.name for p in store.glob('*.json')}
    assert 2 <= len(kept) < 5                      # interrupted half-way (4 samples + 1 step)
    assert not list(store.glob('.tmp-*'))          # no torn files
    for p in store.glob('*.json'):
        json.loads(p.read_text())                  # every kept file is a whole result
    # the same command again resumes: the kept evaluations are not run again
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if 'designs ranked' in ln)
    evaluated = int(line.split('(')[1].split(' evaluated')[0])
    reused = int(line.split('evaluated, ')[1].split(' from the store')[0])
    assert reused >= len(kept)
    assert evaluated + reused == len({p.name for p in store.glob('*.json')})
    assert kept <= {p.name for p in store.glob('*.json')}
    assert (out / 'report.md').is_file() and (out / 'designs.csv').is_file()


def test_a_killed_worker_loses_nothing_and_the_study_completes(subject, tmp_path):
    subject_file = write_subject(subject, tmp_path / 'subject.yaml')
    out = tmp_path / 'study'
    proc = subprocess.Popen(_fit_cmd(tmp_path, out, subject_file, ['--workers', '2', '--max-evaluations', '0']),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store = out / 'evaluations'
    try:
        assert _wait_for(lambda: len(list(store.glob('*.json'))) >= 1, 120)
        kept = {p.name for p in store.glob('*.json')}
        workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                   if 'spawn_main' in ' '.join(c.cmdline())]
        assert workers
        os.kill(workers[0].pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert 'a worker died' in err
    done = {p.name for p in store.glob('*.json')}
    assert kept <= done and len(done) == SPACE['sampling']['samples']
    # the completed study equals an uninterrupted in-process evaluation of the same designs
    from knee_bringup.fitting.evaluate import make_context
    from knee_bringup.fitting.subject import load_subject
    subj = load_subject(subject_file)
    cases = load_gait_cases([DATA / 'PiG_Motion3_FF.c3d'], subj, sides=['left'], max_cycles=1)
    ctx = make_context(subj, cases, 'full')
    space = load_design_space(tmp_path / 'designs.yaml')
    with Runner(ctx, ResultStore(tmp_path / 'ref'), workers=1, progress=False) as runner:
        ref = runner.evaluate(sample_designs(space))
    stored = {p.stem: json.loads(p.read_text()) for p in store.glob('*.json')}
    assert set(stored) == {r['key'] for r in ref}
    for r in ref:
        a = {k: v for k, v in stored[r['key']].items() if k not in ('eval_time_s', 'name')}
        b = {k: v for k, v in r.items() if k not in ('eval_time_s', 'name')}
        assert a == b


def test_a_pool_worker_takes_the_context_once_and_each_task_only_its_design(context, space) -> None:
    """The process pool sends the study's context to each worker when it starts (its
    initializer) and then only the designs: a worker that never got it says so, and one that
    did evaluates a design exactly as evaluate_design does with the context itself (the pool
    against a Dask cluster, bit for bit: above)."""
    from knee_bringup.fitting import executor
    from knee_bringup.fitting.evaluate import evaluate_design
    design = sample_designs(space)[0]
    saved = executor._WORKER_CTX
    try:
        executor._WORKER_CTX = None
        with pytest.raises(RuntimeError, match='without its study context'):
            executor._evaluate_in_worker(design)
        executor._init_worker(context)
        got = executor._evaluate_in_worker(design)
    finally:
        executor._WORKER_CTX = saved
    assert _strip([got]) == _strip([evaluate_design(design, context)])

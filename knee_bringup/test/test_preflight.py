"""The graph fails fast and clearly (issue 11 section 3): real ``knee`` processes, real files.

* ``knee launch`` checks ``--params`` and ``--input`` before it starts any node, as ``knee
  simulate`` does: a bad value, an unknown parameter or node section (with the nearest valid
  name) or a truncated C3D is one line naming the user's file and field, exit 2, within 5 s, and
  no node, run directory or generated file.
* ``knee simulate`` refuses the same unknown names.
* The names a section may set are those the nodes declare (checked against real rclpy nodes).
* A node that cannot work (the controller without its MPC) stops the whole run at once.
* Ctrl-C or SIGTERM at any moment of the start-up ends every process without a traceback.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from knee_bringup.cli import main as knee_main
from knee_bringup.launcher import bundled_input

PY = sys.executable
#: the limit of issue 11: a bad file is refused within 5 s
REFUSED_WITHIN_S = 5.0


def _knee(*args: str, cwd: Path) -> tuple[subprocess.CompletedProcess[str], float]:
    start = time.monotonic()
    res = subprocess.run([PY, '-m', 'knee_bringup.cli', *args], capture_output=True, text=True,
                         cwd=cwd, timeout=120)
    return res, time.monotonic() - start


def _truncated_c3d(tmp_path: Path) -> Path:
    path = tmp_path / 'truncated.c3d'
    path.write_bytes(bundled_input().read_bytes()[:100_000])
    return path


BAD_PARAMS = {
    'negative_lead': ('model_node:\n  ros__parameters:\n    screw_lead_m: -0.005\n',
                      "field 'screw_lead_m' = -0.005 outside"),
    'negative_horizon': ('controller_node:\n  ros__parameters:\n    horizon_steps: -3\n',
                         'horizon_steps: -3 is below the minimum 2'),
    'misspelt_parameter': ('model_node:\n  ros__parameters:\n    screw_leed_m: 0.005\n',
                           "model_node: unknown parameter 'screw_leed_m' "
                           "(did you mean 'screw_lead_m'?)"),
    'misspelt_section': ('modle_node:\n  ros__parameters:\n    screw_lead_m: 0.005\n',
                         "unknown node section 'modle_node' (did you mean 'model_node'?)"),
    'misspelt_controller': ('controller_node:\n  ros__parameters:\n    horizon_step: 20\n',
                            "controller_node: unknown parameter 'horizon_step' "
                            "(did you mean 'horizon_steps'?)"),
    'misspelt_mocap': ('mocap_node:\n  ros__parameters:\n    cuttoff_hz: 6.0\n',
                       "mocap_node: unknown parameter 'cuttoff_hz' (did you mean 'cutoff_hz'?)"),
    'misspelt_wildcard': ('/**:\n  ros__parameters:\n    use_sim_tme: true\n',
                          "/**: unknown parameter 'use_sim_tme' (did you mean 'use_sim_time'?)"),
}


@pytest.mark.parametrize('case', sorted(BAD_PARAMS) + ['truncated_input'])
def test_launch_refuses_bad_input_before_any_node(tmp_path: Path, case: str) -> None:
    if case == 'truncated_input':
        bad = _truncated_c3d(tmp_path)
        args = ['--input', str(bad)]
        expected = 'truncated: the header declares 293 frames'
    else:
        text, expected = BAD_PARAMS[case]
        bad = tmp_path / f'{case}.yaml'
        bad.write_text(text)
        args = ['--params', str(bad)]
    out = tmp_path / 'run'
    res, elapsed = _knee('launch', '--mode', 'orthosis', *args, '--out', str(out), cwd=tmp_path)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f'knee launch: error: {bad}'), lines[0]
    assert expected in lines[0]
    assert 'Traceback' not in res.stderr and res.stdout == ''      # no node was started
    assert not out.exists()                 # no run directory, no generated model_params.yaml
    assert elapsed < REFUSED_WITHIN_S, elapsed


@pytest.mark.parametrize('case', ['misspelt_parameter', 'misspelt_section',
                                  'misspelt_controller'])
def test_simulate_refuses_unknown_names(tmp_path: Path, case: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    text, expected = BAD_PARAMS[case]
    bad = tmp_path / 'p.yaml'
    bad.write_text(text)
    out = tmp_path / 'run'
    assert knee_main(['simulate', '--mode', 'orthosis', '--params', str(bad),
                      '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f'knee simulate: error: {bad}: {expected}' or expected in err, err
    assert not out.exists()


def test_a_file_for_launch_serves_simulate(tmp_path: Path) -> None:
    """Node-only parameters (the controller's lockstep, the mocap node's cutoff) and rclpy's own
    are valid names: one --params file serves knee simulate and knee launch."""
    from knee_bringup.preflight import check_params_file
    from knee_orthosis_ctrl.params import load_controller_params
    good = tmp_path / 'good.yaml'
    good.write_text('controller_node:\n  ros__parameters:\n    lockstep: true\n'
                    '    horizon_steps: 15\n    use_sim_time: true\n'
                    'mocap_node:\n  ros__parameters:\n    cutoff_hz: 6.0\n'
                    'model_node:\n  ros__parameters:\n    screw_lead_m: 0.006\n'
                    '    publish_rate_hz: 100.0\n'
                    'recorder_node:\n  ros__parameters:\n    queue_depth: 500\n'
                    '/**:\n  ros__parameters:\n    use_sim_time: true\n')
    check_params_file(good)
    assert load_controller_params(good).horizon_steps == 15


def test_section_names_are_the_graph_nodes() -> None:
    from knee_bringup.graph import build_graph
    from knee_bringup.preflight import NODE_PARAMETER_NAMES
    from knee_orthosis_ctrl.params import GRAPH_NODE_NAMES
    for mode in ('healthy', 'orthosis'):
        names = {s.name for s in build_graph(mode, markers=True)}
        assert names == set(GRAPH_NODE_NAMES) == set(NODE_PARAMETER_NAMES)


def test_parameter_names_are_those_the_real_nodes_declare(tmp_path: Path) -> None:
    """Each node's valid names equal the parameters a real rclpy instance of it declares."""
    code = r'''
import json, sys, rclpy
from rclpy.node import Node
rclpy.init()
from knee_bringup.preflight import node_parameter_names
from knee_orthosis_ctrl.controller_node import ControllerNode
from knee_model.model_node import make_node_class as model
from knee_mocap.mocap_node import make_node_class as mocap
from knee_bringup.recorder_node import RecorderNode
from knee_bringup.visualizer_node import VisualizerNode
out = {}
for name, make in (('controller_node', ControllerNode), ('model_node', model()),
                   ('mocap_node', mocap()), ('recorder_node', RecorderNode),
                   ('visualizer_node', VisualizerNode)):
    node = make()
    plain = Node('plain_' + name)
    declared = set(node._parameters) - set(plain._parameters)
    out[name] = [sorted(declared), sorted(node_parameter_names(name))]
print(json.dumps(out))
sys.stdout.flush()
import os; os._exit(0)
'''
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    res = subprocess.run([PY, '-c', code, '--ros-args', '-p', f'bag_path:={tmp_path / "bag"}'],
                         capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    import json
    found = json.loads(res.stdout.strip().splitlines()[-1])
    for name, (declared, checked) in found.items():
        # the model node declares the orthosis fields too: its plant's orthosis is built from
        # them, as knee simulate and the controller's prediction model build theirs
        assert declared == checked, name


def test_a_node_that_cannot_work_stops_the_run_at_once(tmp_path: Path) -> None:
    """The controller logs 'controller not built' and stays up when its MPC cannot be built
    (here: its prediction model's file has a negative screw lead): the run stops at once with that
    line, exit 1, instead of waiting for the ready timeout."""
    import argparse

    from knee_bringup import launcher
    bad = tmp_path / 'model.yaml'
    bad.write_text('model_node:\n  ros__parameters:\n    screw_lead_m: -0.005\n')
    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    args = parser.parse_args(['--mode', 'orthosis', '--out', str(tmp_path / 'run'),
                              '--domain', os.environ.get('ROS_DOMAIN_ID', '0') or '0'])
    plan = launcher.make_plan(args)
    plan.out_dir.mkdir(parents=True)
    argvs = launcher.commands(plan)
    argvs['controller'] += ['-p', f'model_params_file:={bad}']
    import io

    from knee_bringup.process_group import ProcessGroup
    log = io.StringIO()
    status = launcher.run_graph(plan, argvs, ready_timeout_s=600.0, group=ProcessGroup(out=log))
    text = log.getvalue()
    assert status == 1, text
    assert "controller not built: " in text and "screw_lead_m" in text
    assert '[launch] controller cannot work' in text
    assert 'timed out' not in text and 'Traceback' not in text, text


def _start_launch(tmp_path: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    return subprocess.Popen([PY, '-m', 'knee_bringup.cli', 'launch', '--mode', 'orthosis',
                             '--out', str(tmp_path / 'run')], env=env, cwd=tmp_path, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _wait_for_imports(proc: subprocess.Popen[str], timeout_s: float = 1.0) -> None:
    """Until the command's own imports have begun (the first extension module from the
    environment's site-packages is mapped), at most ``timeout_s``: before that the interpreter may
    still be initialising (its ``site`` module), where no program can catch a signal, which on a
    loaded machine takes longer than a tenth of a second; the cap keeps the signal inside the
    start-up (the graph's nodes start seconds later) where the maps do not show it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            maps = psutil.Process(proc.pid).memory_maps()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            return
        if any('site-packages' in m.path and m.path.endswith('.so') for m in maps):
            return
        time.sleep(0.01)


def _read_until(proc: subprocess.Popen[str], marker: str) -> list[str]:
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line.rstrip('\n'))
        if marker in line:
            return lines
    raise AssertionError(f'{marker!r} never came:\n' + '\n'.join(lines))


#: moments of the start-up: the command's imports (0.1 s, 0.3 s after they began), the checks,
#: each node's start, a node's first line, readiness
MOMENTS = ('0.1 s', '0.3 s', '1.0 s', '[launch] ROS domain', '[recorder]', '[controller]',
           'starting the replay')


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('moment', MOMENTS)
def test_a_stop_during_start_up_is_no_traceback(tmp_path: Path, sig: int, moment: str) -> None:
    proc = _start_launch(tmp_path)
    if moment.endswith(' s'):
        _wait_for_imports(proc)
        time.sleep(float(moment[:-2]))      # not a limit: a moment of the command's imports
        lines = []
    else:
        lines = _read_until(proc, moment)
    tree = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
    proc.send_signal(sig)
    rest, _ = proc.communicate(timeout=60)
    log = '\n'.join(lines) + '\n' + rest
    assert proc.returncode == 128 + sig, log
    assert 'Traceback' not in log and 'KeyboardInterrupt' not in log, log
    assert 'Error' not in log.replace('[ERROR]', ''), log
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(psutil.pid_exists(p) and psutil.Process(p).status()
                                              != psutil.STATUS_ZOMBIE for p in tree):
        time.sleep(0.1)
    assert not [p for p in tree if psutil.pid_exists(p)
                and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]


def test_an_accelerometer_log_is_checked_as_the_mocap_node_reads_it(tmp_path: Path) -> None:
    """`knee launch --measurement imu --input LOG`: a log with a thigh and a shank sensor passes
    (the mocap node replays its IMU stream); one without the pair is refused in one line."""
    from knee_bringup.preflight import check_recording
    from knee_mocap.accel import write_accelerometer_log
    from knee_mocap.recording import load_recording
    from knee_mocap.virtual_imu import virtual_accelerometer_log
    log = virtual_accelerometer_log(load_recording(bundled_input()), sides=('left',))
    assert log.counts is not None
    good = write_accelerometer_log(tmp_path / 'imu.csv', log.time_s, log.counts, unit='counts',
                                   rate_hz=log.rate_hz, params=log.params)
    check_recording(good, 'left')
    shank = {k: v for k, v in log.counts.items() if k.endswith('shank')}
    bad = write_accelerometer_log(tmp_path / 'shank_only.csv', log.time_s, shank, unit='counts',
                                  rate_hz=log.rate_hz, params=log.params)
    with pytest.raises(ValueError, match='no thigh/shank accelerometer pair') as exc:
        check_recording(bad, 'left')
    assert str(bad) in str(exc.value) and '\n' not in str(exc.value)


#: a node module whose import gets a stop signal inside a weak-reference callback, where Python
#: cannot raise it (it prints "Exception ignored" and goes on); as the import system's module-lock
#: callbacks did in a CI run (a recorder printed that traceback and ran on)
SWALLOWING_NODE = '''
import os
import signal
import weakref


class _Thing:
    pass


def _callback(ref):
    os.kill(os.getpid(), signal.SIG)
    for _ in range(100000):            # the handler runs here, inside the callback
        pass


_thing = _Thing()
_ref = weakref.ref(_thing, _callback)
del _thing


def main():
    print('node started', flush=True)
    return 0
'''


#: a node module whose import is stopped inside an object's ``__init__``: the half-built object's
#: ``__del__`` then fails (as an rclpy Executor stopped in its ``__init__`` did in a CI run:
#: "Exception ignored in: Executor.__del__ ... AttributeError: ... '_sigint_gc'")
HALF_BUILT_NODE = '''
import os
import signal


class _Executor:
    def __init__(self):
        os.kill(os.getpid(), signal.SIG)
        for _ in range(100000):            # the stop interrupts here
            pass
        self._sigint_gc = None

    def __del__(self):
        if self._sigint_gc is not None:   # AttributeError on the half-built object
            pass


_Executor()


def main():
    print('node started', flush=True)
    return 0
'''


@pytest.mark.parametrize('module', [SWALLOWING_NODE, HALF_BUILT_NODE], ids=['callback', 'half-built'])
@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_a_stop_python_cannot_raise_still_stops_the_node_quietly(tmp_path: Path, sig: str,
                                                                 module: str) -> None:
    """node_process.run: the stop that came inside the callback is not printed, nor the failing
    finalizer of an object the stop left half-built, and the node whose stop came while it was
    imported does not start: status 0, no output at all."""
    (tmp_path / 'swallowing_node.py').write_text(module.replace('signal.SIG)', f'signal.{sig})'))
    code = ('import sys; from knee_bringup.node_process import run; '
            "sys.exit(run('swallowing_node', 'main'))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(tmp_path)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    done = subprocess.run([PY, '-c', code], env=env, cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done
    assert done.stdout == '' and done.stderr == '', done


def test_a_stop_inside_an_extension_modules_initialisation_is_an_interruption(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """SIGINT while an extension module initialises: the handler's exception comes out of the
    import as ``ImportError('initialization failed')`` (CPython / pybind11 turn whatever the init
    raised into that; scipy's HiGHS bindings in a CI run, which then printed a traceback).  The
    command reports the interruption and exits 130; an ImportError without a stop is not hidden."""
    import importlib

    def import_with_a_stop(name: str) -> None:
        try:
            os.kill(os.getpid(), signal.SIGINT)      # the real handler runs here
            time.sleep(1.0)
        except KeyboardInterrupt as exc:
            raise ImportError('initialization failed') from exc
        raise AssertionError('the SIGINT handler did not run')

    monkeypatch.setattr(importlib, 'import_module', import_with_a_stop)
    assert knee_main(['launch']) == 130
    err = capsys.readouterr().err
    assert 'knee launch: interrupted' in err and 'Traceback' not in err

    def broken_import(name: str) -> None:
        raise ImportError('initialization failed')
    monkeypatch.setattr(importlib, 'import_module', broken_import)
    with pytest.raises(ImportError):
        knee_main(['launch'])

"""``knee launch --compose``: the mocap, model and controller nodes in one process
(:mod:`knee_bringup.compose`).

* the composed process's command line: each member keeps exactly the ROS arguments of its own
  process (name, parameter files, overrides, remappings), the mocap replay is deferred, and a
  malformed command line is refused in one line;
* the real process with the real nodes on real DDS: a member with a bad parameter ends it with
  one line naming the node (exit 2, as the node's own process), a deferred one when it is made;
  a stop before the start signal makes no replay; the start signal makes the deferred mocap
  node (after the signal: its log line's time), which replays the bundled walk to its end;
  SIGINT then stops every member, exit 0.

That a composed graph equals ``knee simulate`` sample by sample in every mode is
``tests/test_graph_vs_simulate.py`` (its twin run is composed).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from knee_bringup import compose
from knee_bringup.compose import Member, parse_members
from knee_bringup.graph import runs_node_process
from knee_bringup.launcher import (COMPOSED, COMPOSED_KEY, add_arguments, bundled_input,
                                   commands, make_plan)


def test_members_round_trip_through_the_command_line() -> None:
    members = [Member('model', 'knee_model.model_node',
                      ('--ros-args', '-r', '__node:=model_node', '-p', 'mode:=healthy')),
               Member('mocap', 'knee_mocap.mocap_node',
                      ('--ros-args', '-r', '__node:=mocap_node'), deferred=True)]
    argv = compose.command(members, python='py')
    assert argv[0] == 'py' and runs_node_process(argv)
    assert parse_members(argv[3:]) == members
    assert [m.node_name for m in members] == ['model_node', 'mocap_node']


@pytest.mark.parametrize('argv, error', [
    ([], 'no members'),
    (['--ros-args'], 'must begin with --member'),
    (['--member', 'model'], 'needs KEY and MODULE'),
    (['--member', 'model', 'knee_model.model_node', '-p', 'a:=1'], 'must begin with --ros-args'),
    (['--member', 'a', 'm', '--ros-args', '--member', 'a', 'm', '--ros-args'], 'given twice'),
])
def test_a_malformed_command_line_is_refused_in_one_line(argv: list[str], error: str) -> None:
    with pytest.raises(ValueError, match=error):
        parse_members(argv)


def _plan(tmp_path: Path, *extra: str):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return make_plan(parser.parse_args(['--out', str(tmp_path / 'run'), '--no-stance',
                                        '--reference-subject', *extra]))


def test_compose_keeps_each_nodes_own_arguments(tmp_path: Path) -> None:
    own = commands(_plan(tmp_path))
    composed = commands(_plan(tmp_path, '--compose'))
    assert set(composed) == set(own) - set(COMPOSED) | {COMPOSED_KEY}
    assert composed['recorder'] == own['recorder']
    argv = composed[COMPOSED_KEY]
    assert runs_node_process(argv)
    members = parse_members(argv[3:])
    assert [m.key for m in members] == list(COMPOSED)
    for m in members:
        mine = own[m.key]
        assert list(m.ros_args) == mine[mine.index('--ros-args'):]
        assert m.deferred == (m.key == 'mocap')      # the replay starts once the others are up
    assert [m.module for m in members] == ['knee_model.model_node',
                                           'knee_orthosis_ctrl.controller_node',
                                           'knee_mocap.mocap_node']


class _Process:
    """A composed process with its output read line by line."""

    def __init__(self, members: list[Member]) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
        self.proc = subprocess.Popen(compose.command(members), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env=env)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    def wait_for(self, text: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        self.stop()
        pytest.fail(f'no {text!r} in the output:\n' + '\n'.join(self.lines))

    def stop(self, sig: int = signal.SIGINT) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        code = self.proc.wait(timeout=30)
        self._reader.join(timeout=5)
        return code


def _model(*params: str) -> Member:
    args = ['--ros-args', '-r', '__node:=model_node', '-p', 'compile_plant:=false']
    for p in params:
        args += ['-p', p]
    return Member('model', 'knee_model.model_node', tuple(args))


def _mocap(*params: str) -> Member:
    args = ['--ros-args', '-r', '__node:=mocap_node', '-p', f'input_file:={bundled_input()}',
            '-p', 'fast:=true', '-p', 'publish_clock:=true']
    for p in params:
        args += ['-p', p]
    return Member('mocap', 'knee_mocap.mocap_node', tuple(args), deferred=True)


def _stamp_s(line: str) -> float:
    """The wall time of a ROS log line (``[INFO] [1798165860.567799282] [node]: ...``)."""
    return float(line.split('] [', 1)[1].split(']', 1)[0])


def test_a_member_with_a_bad_parameter_ends_the_process_naming_it() -> None:
    p = _Process([_model('mode:=sideways'), _mocap()])
    code = p.proc.wait(timeout=60)
    p._reader.join(timeout=5)
    assert code == compose.BAD_NODE_EXIT, '\n'.join(p.lines)
    errors = [line for line in p.lines if line.startswith('model_node:')]
    assert errors == ["model_node: error: parameter 'mode': 'sideways' not one of healthy, orthosis, "
                      'assist'], '\n'.join(p.lines)
    assert not any('Traceback' in line for line in p.lines)


def test_a_deferred_member_with_a_bad_parameter_is_named_when_it_is_made() -> None:
    p = _Process([_model(), _mocap('fast_rate_hz:=-1.0')])
    p.wait_for('[model_node]: healthy mode')
    p.proc.send_signal(compose.START_SIGNAL)
    code = p.proc.wait(timeout=60)
    p._reader.join(timeout=5)
    assert code == compose.BAD_NODE_EXIT, '\n'.join(p.lines)
    errors = [line for line in p.lines
              if line.startswith(('mocap_node:', 'model_node:', 'composed:'))]
    assert len(errors) == 1 and errors[0].startswith('mocap_node: error: '), '\n'.join(p.lines)
    assert 'fast_rate_hz' in errors[0]
    assert not any('Traceback' in line for line in p.lines)


def test_a_stop_before_the_start_signal_makes_no_replay() -> None:
    p = _Process([_model(), _mocap()])
    p.wait_for('[model_node]: healthy mode')
    time.sleep(3.0)       # long enough for a mocap node made at once to load the walk and say so
    assert p.stop() == 0, '\n'.join(p.lines)
    assert not any('[mocap_node]' in line for line in p.lines), '\n'.join(p.lines)
    assert not any('Traceback' in line for line in p.lines)


def test_the_start_signal_makes_the_deferred_replay() -> None:
    p = _Process([_model(), _mocap()])
    p.wait_for('[model_node]: healthy mode')
    time.sleep(1.0)
    sent = time.time()
    p.proc.send_signal(compose.START_SIGNAL)
    p.wait_for('end of recording: 293 frames published on /mocap/vicon/joint_states')
    assert p.stop() == 0, '\n'.join(p.lines)
    replaying = [line for line in p.lines if '[mocap_node]: replaying' in line]
    assert len(replaying) == 1
    assert _stamp_s(replaying[0]) > sent            # made after the signal, not before
    assert not any('Traceback' in line for line in p.lines)


if __name__ == '__main__':
    sys.exit(pytest.main([__file__, '-q']))

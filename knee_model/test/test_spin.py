"""knee_model.spin: the executor every node runs on (real rclpy, real DDS, real signals).

A node process spun by :func:`knee_model.spin.spin` takes every message a publisher sends at
100 Hz, runs its timer on the clock it is given, and ends cleanly and at once on SIGINT and on
SIGTERM, with either executor (the EventsExecutor's own ``spin()`` busy-waits after a signal
instead of returning; the slices must not).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_msgs.msg import Float64

from knee_model.spin import (EXECUTOR_ENV, SPIN_SLICE_S, executor_kind, make_executor, spin,
                             use_realtime_priority)

#: the node process: counts messages on /spin_test, prints its counts when it ends
NODE = '''
import sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Float64
from knee_model.spin import spin
rclpy.init()
node = Node('spin_test_node')
got, ticks = [], []
node.create_subscription(Float64, '/spin_test', lambda m: got.append(m.data), 100)
node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
print('up', flush=True)
how = 'none'
try:
    spin(node)
except KeyboardInterrupt:
    how = 'KeyboardInterrupt'
except ExternalShutdownException:
    how = 'ExternalShutdownException'
print('stopped', how, len(got), len(ticks), time.monotonic(), flush=True)
node.destroy_node()
rclpy.try_shutdown()
'''


def test_the_environment_picks_the_executor(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(EXECUTOR_ENV, raising=False)
    assert executor_kind() == 'events'
    monkeypatch.setenv(EXECUTOR_ENV, ' Single ')
    assert executor_kind() == 'single'
    monkeypatch.setenv(EXECUTOR_ENV, 'multi')
    with pytest.raises(ValueError, match=f'{EXECUTOR_ENV}=.multi.: not one of events, single'):
        executor_kind()


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_spin_ends_when_asked_and_runs_the_callbacks(kind: str,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(EXECUTOR_ENV, kind)
    rclpy.init()
    try:
        node = Node('spin_until_test')
        ticks: list[float] = []
        node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
        t0 = time.monotonic()
        ex = spin(node, until=lambda: len(ticks) >= 20)
        took = time.monotonic() - t0
        # 20 ticks of a 10 ms timer: 0.2 s, and the stop is seen within one event of it
        assert len(ticks) == 20
        assert 0.15 < took < 0.2 + 2 * SPIN_SLICE_S
        # the executor goes on where spin left it
        end = time.monotonic() + 0.1
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        assert len(ticks) >= 25
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


@pytest.mark.parametrize('executor', [SingleThreadedExecutor, EventsExecutor])
def test_a_stop_between_the_check_and_the_wait_is_a_clean_stop(executor: type) -> None:
    """A stop signal shuts the context down: when that falls between spin's check of the context
    and the executor's wait set, the SingleThreadedExecutor raised rclpy's RCLError ("the given
    context is not valid"; CI saw a node exit 1 with it on SIGTERM).  ``until`` runs in that
    window, so it can shut the context down there, every time."""
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node('spin_race_test', context=ctx)
    ex = executor(context=ctx)
    ex.add_node(node)

    def stop_in_the_window() -> bool:
        rclpy.shutdown(context=ctx)
        return False
    try:
        with pytest.raises(ExternalShutdownException):
            spin(node, until=stop_in_the_window, executor=ex)
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize('kind', ['events', 'single'])
@pytest.mark.parametrize('signum,raised', [(signal.SIGINT, 'KeyboardInterrupt'),
                                           (signal.SIGTERM, 'ExternalShutdownException')])
def test_a_node_takes_every_message_and_a_signal_ends_it_at_once(
        kind: str, signum: int, raised: str) -> None:
    env = dict(os.environ, **{EXECUTOR_ENV: kind}, PYTHONUNBUFFERED='1')
    proc = subprocess.Popen([sys.executable, '-c', NODE], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    rclpy.init()
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == 'up'
        pub_node = Node('spin_test_publisher')
        pub = pub_node.create_publisher(Float64, '/spin_test', 100)
        ex = make_executor(pub_node)
        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)                    # the node's side of the match is complete as well
        sent = 200
        for i in range(sent):              # 2 s at 100 Hz
            pub.publish(Float64(data=float(i)))
            time.sleep(0.01)
        time.sleep(0.3)
        t_signal = time.monotonic()
        proc.send_signal(signum)
        out, _ = proc.communicate(timeout=10)
        ex.shutdown()
        pub_node.destroy_node()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        rclpy.try_shutdown()
    assert proc.returncode == 0, out
    words = out.split()
    assert words[0] == 'stopped', out
    how, got, ticks, t_end = words[1], int(words[2]), int(words[3]), float(words[4])
    assert how == raised
    assert got == sent, out                # reliable, depth 100: not one message lost
    assert ticks >= 200                    # 10 ms timer over at least the 2.3 s of sending
    # the loop saw the signal within a slice (plus the interpreter's own latency)
    assert t_end - t_signal < SPIN_SLICE_S + 0.4, out


#: a node that declares the priority parameter, with a Python worker thread started before it
#: spins; prints its worker's thread id once its timer has run (the priority applied by then)
PRIORITY_NODE = '''
import threading, time
import rclpy
from rclpy.node import Node
from knee_model.spin import declare_priority, spin
rclpy.init()
node = Node('priority_test_node')
declare_priority(node)
stop = threading.Event()
worker = threading.Thread(target=stop.wait, daemon=True)
worker.start()
def tick():
    if not tick.said:
        print('spinning', worker.native_id, threading.get_native_id(), flush=True)
        tick.said = True
tick.said = False
node.create_timer(0.01, tick)
try:
    spin(node, until=lambda: time.monotonic() > deadline)
finally:
    stop.set()
'''


def _fifo_permitted(priority: int) -> bool:
    """Whether this process may put a thread on SCHED_FIFO at ``priority`` (root, CAP_SYS_NICE,
    an rtprio limit): tried on a short-lived thread of its own."""
    result: list[bool] = []

    def attempt() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            result.append(True)
        except PermissionError:
            result.append(False)

    t = threading.Thread(target=attempt)
    t.start()
    t.join()
    return result[0]


def _run_priority_node(priority: int, prefix: list[str]) -> tuple[dict[int, tuple[int, int]],
                                                                    int, int, str]:
    """Start :data:`PRIORITY_NODE` with ``realtime_priority`` (under the ``prefix`` command),
    and read each of its threads' (policy, priority) while it spins."""
    code = 'deadline = __import__("time").monotonic() + 6.0\n' + PRIORITY_NODE
    proc = subprocess.Popen(prefix + [sys.executable, '-c', code, '--ros-args', '-p',
                                      f'realtime_priority:={priority}'],
                            env=dict(os.environ, PYTHONUNBUFFERED='1'), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert proc.stdout is not None
        seen = []
        while True:
            line = proc.stdout.readline()
            seen.append(line)
            if not line or line.startswith('spinning'):
                break
        line = line.split()
        assert line and line[0] == 'spinning', seen
        worker, main = int(line[1]), int(line[2])
        sched = {}
        for tid in map(int, os.listdir(f'/proc/{proc.pid}/task')):
            try:
                sched[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            except ProcessLookupError:
                pass
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    out = ''.join(seen) + out
    assert proc.returncode == 0, out
    return sched, worker, main, out


def test_a_node_given_a_priority_spins_on_sched_fifo() -> None:
    """``realtime_priority`` 10: the spinning thread and the middleware's threads (DDS, the
    executor's) on SCHED_FIFO 10, the node's own Python worker left on normal scheduling; where
    the machine refuses it (no CAP_SYS_NICE, no rtprio limit), one warning and every thread on
    normal scheduling: the node runs either way."""
    sched, worker, main, out = _run_priority_node(10, [])
    assert len(sched) >= 4, sched                       # main, worker and the middleware's
    others = {tid: s for tid, s in sched.items() if tid not in (worker, main)}
    assert sched[worker] == (os.SCHED_OTHER, 0)
    if _fifo_permitted(10):
        assert sched[main] == (os.SCHED_FIFO, 10), out
        assert set(others.values()) == {(os.SCHED_FIFO, 10)}, (others, out)
        assert 'realtime_priority 10: threads on SCHED_FIFO' in out and 'not permitted' not in out
    else:
        assert set(sched.values()) == {(os.SCHED_OTHER, 0)}, out
        assert 'SCHED_FIFO not permitted' in out


@pytest.mark.skipif(os.geteuid() != 0, reason='dropping CAP_SYS_NICE needs root (without it the '
                    'refusal is what the test above sees)')
def test_a_refused_priority_is_one_warning_and_normal_scheduling() -> None:
    """Without CAP_SYS_NICE (dropped with setpriv) and with an rtprio limit of 0, the priority
    is refused: one warning naming the parameter and what it needs, every thread on normal
    scheduling, and the node spins on (its timer ran)."""
    prefix = ['prlimit', '--rtprio=0', 'setpriv', '--inh-caps=-sys_nice',
              '--bounding-set=-sys_nice', '--']
    sched, worker, main, out = _run_priority_node(10, prefix)
    assert set(sched.values()) == {(os.SCHED_OTHER, 0)}, (sched, out)
    warnings = [ln for ln in out.splitlines() if 'SCHED_FIFO not permitted' in ln]
    assert len(warnings) == 1 and 'realtime_priority 10' in warnings[0], out
    assert 'CAP_SYS_NICE or an rtprio limit' in warnings[0]


def test_the_priority_is_checked() -> None:
    with pytest.raises(ValueError, match='realtime_priority 100: must be 0..99'):
        use_realtime_priority(100)

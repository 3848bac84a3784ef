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
import time

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import Float64

from knee_model.spin import EXECUTOR_ENV, SPIN_SLICE_S, executor_kind, make_executor, spin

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

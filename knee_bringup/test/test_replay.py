"""``knee replay`` on real DDS: order, timing against --rate, topic filter, start offset, /clock,
loop, and an incomplete (crashed) bag.

The bag is written by the recorder core: 40 JointState + 40 Float64 + 4 String messages over
0.975 s (25 ms apart), and a recorded /clock 1000 s ahead (so a re-published recorded clock would
be seen).  Timing is checked with a tight lower bound (a replay may not run ahead of its
schedule) and a generous upper bound (load delays).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from scipy.stats import theilslopes
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from knee_bringup.recorder import BagRecorder, jazzy_typestore

TS = jazzy_typestore()
N = 40
DT_NS = 25_000_000
T0_NS = 5_000_000_000  # bag starts at 5 s
SPAN_S = (N - 1) * DT_NS * 1e-9


def _ser(msg: object, msgtype: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, msgtype))


def _write_bag(path: Path, crash_after: int | None = None) -> None:
    T = TS.types
    rec = BagRecorder(path, {'/knee/joint_states': 'sensor_msgs/msg/JointState',
                             '/knee/quadriceps_length_cmd': 'std_msgs/msg/Float64',
                             '/mocap/events': 'std_msgs/msg/String',
                             '/clock': 'rosgraph_msgs/msg/Clock'}).open()
    import numpy as np
    for i in range(N):
        t = T0_NS + i * DT_NS
        stamp = T['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9)
        js = T['sensor_msgs/msg/JointState'](
            header=T['std_msgs/msg/Header'](stamp=stamp, frame_id=''), name=['knee_flexion'],
            position=np.array([float(i)]), velocity=np.array([], float),
            effort=np.array([], float))
        rec.write('/knee/joint_states', t, _ser(js, 'sensor_msgs/msg/JointState'))
        rec.write('/knee/quadriceps_length_cmd', t,
                  _ser(T['std_msgs/msg/Float64'](data=float(i)), 'std_msgs/msg/Float64'))
        late = T['builtin_interfaces/msg/Time'](sec=t // 10**9 + 1000, nanosec=t % 10**9)
        rec.write('/clock', t, _ser(T['rosgraph_msgs/msg/Clock'](clock=late),
                                    'rosgraph_msgs/msg/Clock'))
        if i % 10 == 0:
            rec.write('/mocap/events', t, _ser(T['std_msgs/msg/String'](data=f'{i}'),
                                               'std_msgs/msg/String'))
        if crash_after is not None and i + 1 == crash_after:
            rec.flush()
    if crash_after is None:
        rec.close()
    else:
        rec.abort()  # what a crash leaves: the flushed chunks, no index, no metadata.yaml


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('replay') / 'bag'
    _write_bag(path)
    return path


class Listener:
    """A real rclpy node subscribed to the bag's topics; records (wall time, value)."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('replay_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.got: dict[str, list[tuple[float, float]]] = {}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, typ, get in (
                ('/knee/joint_states', JointState, lambda m: m.position[0]),
                ('/knee/quadriceps_length_cmd', Float64, lambda m: m.data),
                ('/mocap/events', String, lambda m: float(m.data)),
                ('/clock', Clock, lambda m: m.clock.sec + m.clock.nanosec * 1e-9)):
            self.got[topic] = []
            self.node.create_subscription(typ, topic, self._cb(topic, get), qos)

    def _cb(self, topic: str, get: object) -> object:
        def cb(msg: object) -> None:
            self.got[topic].append((time.monotonic(), get(msg)))  # type: ignore[operator]
        return cb

    def values(self, topic: str) -> list[float]:
        return [v for _, v in self.got[topic]]

    def span(self, topic: str) -> float:
        return self.got[topic][-1][0] - self.got[topic][0][0]

    def interval(self, topic: str) -> float:
        """The time between deliveries, as the Theil-Sen slope of arrival time over index: a
        robust fit, so the first few messages, which DDS may deliver together once the
        subscription side has matched too, do not bend it."""
        arrivals = [t for t, _ in self.got[topic]]
        return float(theilslopes(arrivals).slope)

    def spin_while(self, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.002)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def listener() -> Iterator[Listener]:
    lis = Listener()
    yield lis
    lis.close()


def _replay(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path / 'log'))
    return subprocess.Popen([sys.executable, '-m', 'knee_bringup.cli', 'replay', *args],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize('rate', [0.5, 2.0])
def test_order_rate_and_topic_filter(bag: Path, listener: Listener, tmp_path: Path,
                                     rate: float) -> None:
    proc = _replay(tmp_path, str(bag), '--rate', str(rate), '--topics', '/knee/joint_states',
                   '/knee/quadriceps_length_cmd', '--wait-for-subscribers', '1')
    listener.spin_while(proc)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert listener.values('/knee/joint_states') == [float(i) for i in range(N)]
    assert listener.values('/knee/quadriceps_length_cmd') == [float(i) for i in range(N)]
    assert listener.values('/mocap/events') == []  # filtered out
    assert listener.values('/clock') == []  # recorded /clock filtered out too
    expected = SPAN_S / rate
    # the schedule: the interval between deliveries within 10 % of the bag's over the rate (a
    # robust fit: the first deliveries may come together, CI saw 1.62 s of a 1.95 s span), and
    # the whole span at most 0.4 s long (a loaded machine); the two rates differ by a factor 4
    interval = listener.interval('/knee/joint_states')
    assert interval == pytest.approx(DT_NS * 1e-9 / rate, rel=0.1), (interval, rate)
    span = listener.span('/knee/joint_states')
    assert span <= expected + 0.4, (span, expected)


def test_start_offset_and_clock(bag: Path, listener: Listener, tmp_path: Path) -> None:
    proc = _replay(tmp_path, str(bag), '--start-offset', '0.5', '--clock', '50',
                   '--wait-for-subscribers', '1')
    listener.spin_while(proc)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert 'not every message acknowledged' not in err, err
    first = 20  # 0.5 s / 25 ms
    assert listener.values('/knee/joint_states') == [float(i) for i in range(first, N)]
    assert listener.values('/mocap/events') == [20.0, 30.0]
    clock = listener.values('/clock')
    t_start, t_end = (T0_NS + first * DT_NS) * 1e-9, (T0_NS + (N - 1) * DT_NS) * 1e-9
    assert clock == sorted(clock)
    assert clock[0] == pytest.approx(t_start, abs=0.03)
    assert t_end - 1e-6 <= clock[-1] <= t_end + 0.05  # the replayed /clock, not the recorded one
    # 50 Hz over the 0.475 s replayed: about 24 ticks (+ the final one)
    assert 20 <= len(clock) <= 30


def test_loop_repeats_until_ctrl_c(bag: Path, listener: Listener, tmp_path: Path) -> None:
    proc = _replay(tmp_path, str(bag), '--loop', '--rate', '4', '--topics', '/knee/joint_states',
                   '--wait-for-subscribers', '1')
    deadline = time.monotonic() + 60
    while len(listener.got['/knee/joint_states']) < 2 * N + 5 and time.monotonic() < deadline:
        listener.executor.spin_once(timeout_sec=0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    values = listener.values('/knee/joint_states')
    assert values[:2 * N] == [float(i) for i in range(N)] * 2


def test_crashed_bag_is_reported_and_its_flushed_part_replayed(listener: Listener,
                                                               tmp_path: Path) -> None:
    bag = tmp_path / 'crashed'
    _write_bag(bag, crash_after=25)
    proc = _replay(tmp_path, str(bag), '--rate', '4', '--topics', '/knee/joint_states',
                   '--wait-for-subscribers', '1')
    listener.spin_while(proc)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert 'INCOMPLETE' in err and 'metadata.yaml' in err
    assert 'replaying the 78 recovered messages' in err  # 25 x (state, command, clock) + 3 events
    assert listener.values('/knee/joint_states') == [float(i) for i in range(25)]


def test_bad_input_gives_one_line_errors(bag: Path, tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'replay', str(bag),
                          '--topics', '/not/there'], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().count('\n') == 0
    assert '/not/there is not in the bag' in res.stderr
    res = subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'replay',
                          str(tmp_path / 'missing')], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and 'missing: bag does not exist' in res.stderr
    (tmp_path / 'empty').mkdir()
    res = subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'replay',
                          str(tmp_path / 'empty')], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and 'not a rosbag2 bag' in res.stderr


def _write_graph_bag(path: Path, states: int = 294) -> None:
    """A bag shaped like a launched run's: ``states`` /knee/joint_states 10 ms apart, as many
    /mocap/vicon/joint_states, and the recorded /clock."""
    import numpy as np
    T = TS.types
    rec = BagRecorder(path, {'/knee/joint_states': 'sensor_msgs/msg/JointState',
                             '/mocap/vicon/joint_states': 'sensor_msgs/msg/JointState',
                             '/clock': 'rosgraph_msgs/msg/Clock'}).open()
    for i in range(states):
        t = T0_NS + i * 10_000_000
        stamp = T['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9)
        for topic in ('/knee/joint_states', '/mocap/vicon/joint_states'):
            js = T['sensor_msgs/msg/JointState'](
                header=T['std_msgs/msg/Header'](stamp=stamp, frame_id=''),
                name=['knee_flexion'], position=np.array([float(i)]),
                velocity=np.array([], float), effort=np.array([], float))
            rec.write(topic, t, _ser(js, 'sensor_msgs/msg/JointState'))
        rec.write('/clock', t, _ser(T['rosgraph_msgs/msg/Clock'](clock=stamp),
                                    'rosgraph_msgs/msg/Clock'))
    rec.close()


def test_a_subscriber_there_at_the_start_gets_every_message(listener: Listener,
                                                            tmp_path: Path) -> None:
    """Issue 11: a subscriber that exists when `knee replay --rate 2` starts counted 0 to 283 of
    294 /knee/joint_states (the replay published before discovery had matched it, and its
    publishers' history was shallower than a pass).  By default the replay now waits until
    every subscriber the graph shows is matched; a topic published to no one is a warning."""
    bag = tmp_path / 'graph_bag'
    _write_graph_bag(bag)
    for attempt in range(3):
        listener.got = {t: [] for t in listener.got}
        proc = _replay(tmp_path, str(bag), '--rate', '2')
        listener.spin_while(proc)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert listener.values('/knee/joint_states') == [float(i) for i in range(294)], attempt
        assert len(listener.values('/clock')) == 294
        # the Vicon stream had no subscriber: said, with the count
        assert ('knee replay: warning: /mocap/vicon/joint_states: 294 of 294 messages published '
                'with no subscriber') in err
        assert 'warning: /knee/joint_states' not in err and 'warning: /clock' not in err


def test_no_wait_starts_at_once_and_says_who_heard_nothing(bag: Path, tmp_path: Path) -> None:
    proc = _replay(tmp_path, str(bag), '--no-wait', '--topics', '/knee/joint_states')
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert f'warning: /knee/joint_states: {N} of {N} messages published with no subscriber' in err
    res = subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'replay', str(bag),
                          '--no-wait', '--wait-for-subscribers', '1'],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and 'not allowed with argument' in res.stderr

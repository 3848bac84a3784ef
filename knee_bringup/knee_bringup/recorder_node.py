"""recorder_node: record the contract topics into a rosbag2 bag (thin shell over ``recorder.py``).

Parameters (``recorder_node: ros__parameters:``, defaults in ``config/recorder.yaml``):

* ``bag_path`` -- output bag directory, must not exist; empty: ``knee_bag_<UTC time>`` in the
  working directory (as ``ros2 bag record`` names ``rosbag2_<time>``).
* ``storage_id`` -- ``mcap`` (default) or ``sqlite3``.
* ``topics`` -- topics to record; empty: every topic of the contract
  (:data:`knee_bringup.graph.CONTRACT_TOPICS`).
* ``flush_period_s`` -- how often the written data is made durable (a SIGKILL loses at most that).
* ``queue_depth`` -- subscription queue depth (RELIABLE, as the contract's publishers).

* ``timestamps`` -- ``header`` (default): a message's bag time is its own stamp
  (``header.stamp``; a Clock's ``clock``), and for messages without one (commands, events) the
  later of the arrival time and the latest time written; ``receive``: the arrival time on the node
  clock, as ``ros2 bag record``.  In fast mode the recorder's ``/clock`` lags the stream it
  records (its clock subscription keeps only the newest tick), so arrival times would bunch; the
  stamps keep the bag on the recording's time line.  Messages that arrive while the time is still
  0 (before any ``/clock``) get the first non-zero time.

Messages are taken serialized (``raw=True``): nothing is deserialized on the recording path.
On SIGINT / SIGTERM the node takes what is still queued for it, then closes the bag (index,
``metadata.yaml``).  The bag is closed (index,
``metadata.yaml``) on SIGINT / SIGTERM.
"""
from __future__ import annotations

import datetime as _dt
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.clock import Clock, ClockType
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from knee_bringup.graph import CONTRACT_TOPICS
from knee_model.spin import spin
from knee_bringup.recorder import (
    DEFAULT_STORAGE_ID,
    STORAGE_IDS,
    TIMESTAMP_MODES,
    BagRecorder,
    RecorderError,
)


def _message_class(msgtype: str) -> type:
    """The rclpy message class of ``'pkg/msg/Name'``."""
    pkg, _, name = msgtype.split('/')
    module = __import__(f'{pkg}.msg', fromlist=[name])
    return getattr(module, name)


#: messages held while the time is still 0 (beyond that they are written at time 0).
MAX_EARLY = 10000


def declare_parameters(node: Any) -> None:
    """Declare the recorder's parameters on ``node`` (knee launch checks a ``--params`` file's
    names against these, :mod:`knee_bringup.preflight`)."""
    node.declare_parameter('bag_path', '', ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING, read_only=True,
        description='output bag directory (must not exist); empty: knee_bag_<UTC time>'))
    node.declare_parameter('storage_id', DEFAULT_STORAGE_ID, ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING, read_only=True,
        description=f"rosbag2 storage plugin: {' | '.join(STORAGE_IDS)}"))
    node.declare_parameter('topics', [''], ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
        description='topics to record; empty: every contract topic'))
    node.declare_parameter('flush_period_s', 0.5, ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, read_only=True,
        description='period of making the bag durable (wall clock), s',
        floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0)]))
    node.declare_parameter('timestamps', 'header', ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING, read_only=True,
        description=f"bag time of a message: {' | '.join(TIMESTAMP_MODES)} (header: its own "
                    'stamp when it has one, receive: the arrival time on the node clock)'))
    node.declare_parameter('queue_depth', 1000, ParameterDescriptor(
        type=ParameterType.PARAMETER_INTEGER, read_only=True,
        description='subscription queue depth (RELIABLE)',
        integer_range=[IntegerRange(from_value=1, to_value=100000, step=1)]))


class RecorderNode(Node):
    """Subscribes to the topics and hands each serialized message to a :class:`BagRecorder`."""

    def __init__(self) -> None:
        super().__init__('recorder_node')
        declare_parameters(self)

        bag_path = str(self.get_parameter('bag_path').value)
        if not bag_path:
            stamp = _dt.datetime.now(_dt.timezone.utc).strftime('%Y_%m_%d-%H_%M_%S')
            bag_path = f'knee_bag_{stamp}'
        names = [t for t in self.get_parameter('topics').value if t]
        topics = {}
        for name in names or list(CONTRACT_TOPICS):
            if name not in CONTRACT_TOPICS:
                raise RecorderError(f'parameter topics: {name!r} is not a contract topic')
            topics[name] = CONTRACT_TOPICS[name]
        # where the recorded graph lived (issue 15): its domain and discovery range
        network = {'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '0') or '0',
                   'ros_automatic_discovery_range': os.environ.get(
                       'ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET') or 'SUBNET',
                   'ros_namespace': self.get_namespace()}
        self.recorder = BagRecorder(Path(bag_path).absolute(), topics,
                                    storage_id=str(self.get_parameter('storage_id').value),
                                    timestamps=str(self.get_parameter('timestamps').value),
                                    custom_data=network)
        self.recorder.open()
        self._early: list[tuple[str, bytes]] = []

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                         depth=int(self.get_parameter('queue_depth').value),
                         reliability=ReliabilityPolicy.RELIABLE)
        self._subs = [
            self.create_subscription(_message_class(msgtype), topic, self._callback(topic), qos,
                                     raw=True)
            for topic, msgtype in topics.items()]
        self._flush_timer = self.create_timer(
            float(self.get_parameter('flush_period_s').value), self.recorder.flush,
            clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'recording {len(topics)} topics to {self.recorder.path} '
            f'({self.recorder.storage_id}, rosbag2 v9)')

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        def record(data: bytes) -> None:
            try:
                now = self.recorder.stamp(topic, data, self.get_clock().now().nanoseconds)
            except RecorderError as exc:  # a message too short to hold its stamp
                self.get_logger().error(f'{topic}: not recorded: {exc}', throttle_duration_sec=5.0)
                return
            if now == 0 and len(self._early) < MAX_EARLY:
                # on /clock (use_sim_time) before its first message: hold the message and stamp
                # it with the first clock time (a 0 would put it 'before' the whole recording).
                self._early.append((topic, data))
                return
            try:
                while self._early:
                    early_topic, early_data = self._early.pop(0)
                    self.recorder.write(early_topic, now, early_data)
                self.recorder.write(topic, now, data)
            except (RecorderError, OSError) as exc:  # never crash on one message
                self.get_logger().error(f'{topic}: not recorded: {exc}', throttle_duration_sec=5.0)
        return record

    def close(self) -> None:
        """Close the bag (index + metadata.yaml) and log what was recorded."""
        if self.recorder.is_open:
            for topic, data in self._early:  # no /clock ever came: time 0
                self.recorder.write(topic, 0, data)
            self._early.clear()
            self.recorder.close()
            counts = ', '.join(f'{t} {n}' for t, n in self.recorder.counts.items() if n)
            text = (f'closed {self.recorder.path}: {self.recorder.message_count} messages'
                    + (f' ({counts})' if counts else ''))
            self.get_logger().info(text)


#: on SIGINT/SIGTERM, keep taking messages until none came for this long (s), at most DRAIN_MAX_S.
DRAIN_IDLE_S = 0.2
DRAIN_MAX_S = 3.0


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; exit 0 after closing the bag.

    The signals are handled here rather than by rclpy (which would shut the context down at
    once): on a signal the node first takes what is still queued for it -- a graph that stops
    leaves messages in flight -- then closes the bag.
    """
    stop: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    status = 0
    try:
        node = RecorderNode()
        executor = spin(node, until=lambda: bool(stop))
        before = node.recorder.message_count
        idle_since = time.monotonic()
        deadline = idle_since + DRAIN_MAX_S
        while rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            if node.recorder.message_count != before:
                before, idle_since = node.recorder.message_count, time.monotonic()
            elif time.monotonic() - idle_since > DRAIN_IDLE_S:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():                         # a real failure, not the shutdown race (a callback
            raise                              # publishing as SIGINT invalidated the context)
    except (RecorderError, OSError) as exc:
        print(f'recorder_node: error: {exc}', file=sys.stderr)
        status = 2
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in old.items():
            signal.signal(s, handler)
    return status


if __name__ == '__main__':
    sys.exit(main())

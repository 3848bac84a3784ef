"""``knee replay BAG``: publish a recorded rosbag2 bag, like ``ros2 bag play``.

Options as ``ros2 bag play`` users know them: ``--rate R`` (time scale), ``--loop``,
``--start-offset S`` (seconds into the bag), ``--topics T ...`` (only these), ``--clock [HZ]``
(publish ``/clock`` at HZ, default 40 Hz, from the bag's time line; a ``/clock`` recorded in the
bag is then not re-published), ``--delay S``.  Beyond ``ros2 bag play``: ``--info`` prints what
the bag holds and whether it is complete; ``--wait-for-subscribers N`` holds the start until every
topic has N subscribers (up to ``--wait-timeout`` s).

Messages are published serialized, exactly as recorded (header stamps unchanged), at wall times
``start + (t - t0) / rate``.  A bag whose recorder was killed is reported INCOMPLETE on stderr
and only its recoverable part is replayed (see :mod:`knee_bringup.bagutil`).  Ctrl-C stops the
replay (exit 0, as ``ros2 bag play``).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from knee_bringup.bagutil import BagMessage, BagStatus, check_bag, read_messages

HELP = 'publish a recorded bag (rate, loop, start offset, topics, /clock)'
#: default /clock rate of --clock without a value (ros2 bag play's default).
DEFAULT_CLOCK_HZ = 40.0
#: depth of the replay publishers (RELIABLE; deep enough for a burst at a high --rate).
QUEUE_DEPTH = 100
#: at the end, wait at most this long for the subscribers' acknowledgements, s.
ACK_TIMEOUT_S = 5.0


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'{text}: must be > 0')
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f'{text}: must be >= 0')
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``knee replay`` options."""
    parser.add_argument('bag', type=Path, help='rosbag2 bag directory (mcap or sqlite3)')
    parser.add_argument('-r', '--rate', type=_positive, default=1.0,
                        help='playback rate factor (default 1.0)')
    parser.add_argument('-l', '--loop', action='store_true', help='replay again and again')
    parser.add_argument('--start-offset', type=_non_negative, default=0.0, metavar='S',
                        help='start S seconds into the bag')
    parser.add_argument('--topics', nargs='+', metavar='T', default=None,
                        help='replay only these topics')
    parser.add_argument('--clock', type=_positive, nargs='?', const=DEFAULT_CLOCK_HZ,
                        default=None, metavar='HZ',
                        help='publish /clock at HZ from the bag time '
                             f'(default {DEFAULT_CLOCK_HZ:g})')
    parser.add_argument('-d', '--delay', type=_non_negative, default=0.0, metavar='S',
                        help='wait S seconds (wall) after creating the publishers')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='start only when every topic has N subscribers')
    parser.add_argument('--wait-timeout', type=_positive, default=10.0, metavar='S',
                        help='give up waiting for subscribers after S seconds (default 10)')
    parser.add_argument('--domain', type=int, default=None, metavar='N',
                        help='ROS domain to publish on (default: the environment\'s ROS_DOMAIN_ID, '
                             'or 0, where a plain `ros2 bag play` publishes)')
    parser.add_argument('--info', action='store_true',
                        help='print what the bag holds and whether it is complete; no replay')


@dataclass(frozen=True)
class Plan:
    """What to replay: the messages (time order) and the bag time the replay starts at."""

    messages: tuple[BagMessage, ...]
    start_ns: int
    topics: dict[str, str]


def make_plan(status: BagStatus, topics: Sequence[str] | None, start_offset_s: float,
              with_clock: bool) -> Plan:
    """Select the messages to replay (pure)."""
    available = dict(status.topic_types)
    if topics:
        unknown = [t for t in topics if t not in available]
        if unknown:
            raise ValueError(f'{status.path}: topic {unknown[0]} is not in the bag '
                             f"(it holds {', '.join(sorted(available)) or 'nothing'})")
        wanted = {t: available[t] for t in topics}
    else:
        wanted = available
    if with_clock:
        wanted.pop('/clock', None)
    if status.start_ns is None:
        return Plan((), 0, wanted)
    start = status.start_ns + int(round(start_offset_s * 1e9))
    msgs = tuple(m for m in read_messages(status.path, wanted) if m.timestamp_ns >= start)
    return Plan(msgs, start, wanted)


def _message_class(msgtype: str) -> type:
    pkg, kind, name = msgtype.split('/')
    module = __import__(f'{pkg}.{kind}', fromlist=[name])
    return getattr(module, name)


def run(args: argparse.Namespace) -> int:
    """Replay the bag; 0 when done (or stopped with Ctrl-C)."""
    status = check_bag(args.bag)
    if args.info:
        print(status.describe())
        return 0 if status.complete else 1
    if not status.complete:
        print(f'knee replay: warning: {args.bag} is INCOMPLETE ({"; ".join(status.problems)}): '
              f'replaying the {status.message_count} recovered messages', file=sys.stderr)
    plan = make_plan(status, args.topics, args.start_offset, args.clock is not None)

    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    def on_term(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    from knee_bringup.isolation import check_domain, environment_domain
    domain = environment_domain() if args.domain is None else check_domain(args.domain)
    where = ('the environment\'s ROS_DOMAIN_ID' if args.domain is None and 'ROS_DOMAIN_ID' in
             os.environ else 'the default, as ros2 bag play' if args.domain is None else '--domain')
    print(f'knee replay: publishing on ROS domain {domain} ({where}), discovery '
          f"{os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET (the ROS default)')}",
          file=sys.stderr, flush=True)
    previous = signal.signal(signal.SIGTERM, on_term)
    rclpy.init(args=['--ros-args'], domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node('knee_replay')
    try:
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE)
        pubs = {t: node.create_publisher(_message_class(ty), t, qos)
                for t, ty in plan.topics.items()}
        clock_pub = node.create_publisher(Clock, '/clock', 10) if args.clock else None
        if args.wait_for_subscribers > 0:
            deadline = time.monotonic() + args.wait_timeout
            waiting = list(pubs.values()) + ([clock_pub] if clock_pub else [])
            while any(p.get_subscription_count() < args.wait_for_subscribers for p in waiting):
                if time.monotonic() > deadline:
                    short = [p.topic_name for p in waiting
                             if p.get_subscription_count() < args.wait_for_subscribers]
                    raise TimeoutError(f'{args.bag}: no {args.wait_for_subscribers} subscriber(s) '
                                       f'on {short[0]} after {args.wait_timeout:g} s')
                time.sleep(0.02)
        if args.delay:
            time.sleep(args.delay)
        print(f'knee replay: {len(plan.messages)} messages on {len(pubs)} topics from '
              f'{args.bag} at rate {args.rate:g}' + (' (loop)' if args.loop else ''),
              file=sys.stderr, flush=True)
        while True:
            _play_once(plan, pubs, clock_pub, args.rate, args.clock)
            if not args.loop or not plan.messages:
                break
        # stay until every subscriber has acknowledged: a message dropped on the way (a full
        # shared-memory queue) is resent only on the next heartbeat, and never once we are gone
        acked = Duration(seconds=ACK_TIMEOUT_S)
        for pub in list(pubs.values()) + ([clock_pub] if clock_pub else []):
            if not pub.wait_for_all_acked(acked):
                print(f'knee replay: warning: {pub.topic_name}: not every message acknowledged '
                      f'after {ACK_TIMEOUT_S:g} s', file=sys.stderr)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _play_once(plan: Plan, pubs: dict, clock_pub: object, rate: float,
               clock_hz: float | None) -> None:
    """Publish the plan's messages on schedule (and /clock at ``clock_hz``)."""
    from rosgraph_msgs.msg import Clock
    t0 = plan.start_ns
    wall0 = time.monotonic()
    clock_period = 1.0 / clock_hz if clock_hz else None
    next_clock = wall0

    def publish_clock(now: float) -> None:
        bag_ns = t0 + int((now - wall0) * rate * 1e9)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(bag_ns, 1_000_000_000)
        clock_pub.publish(msg)  # type: ignore[attr-defined]

    for message in plan.messages:
        due = wall0 + (message.timestamp_ns - t0) * 1e-9 / rate
        while True:
            now = time.monotonic()
            if clock_period is not None and now >= next_clock:
                publish_clock(now)
                next_clock += clock_period
                if next_clock < now:  # fell behind: do not burst
                    next_clock = now + clock_period
                continue
            if now >= due:
                break
            wake = due if clock_period is None else min(due, next_clock)
            time.sleep(max(0.0, wake - now))
        pubs[message.topic].publish(message.data)
    if clock_pub is not None:
        publish_clock(time.monotonic())

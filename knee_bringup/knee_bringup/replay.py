"""``knee replay BAG``: publish a recorded rosbag2 bag, like ``ros2 bag play``.

Options as ``ros2 bag play`` users know them: ``--rate R`` (time scale), ``--loop``,
``--start-offset S`` (seconds into the bag), ``--topics T ...`` (only these), ``--clock [HZ]``
(publish ``/clock`` at HZ, default 40 Hz, from the bag's time line; a ``/clock`` recorded in the
bag is then not re-published), ``--delay S``.  Beyond ``ros2 bag play``: ``--info`` prints what
the bag holds and whether it is complete.

Subscribers that exist when the replay starts get every message: by default the replay first
waits (up to ``--wait-timeout`` s, then a warning) until every subscriber the ROS graph shows on
its topics is matched, and discovery has been quiet for :data:`DISCOVERY_QUIET_S` (a new
participant may need that long to find the ones already there, see :func:`wait_for_subscribers`);
``--wait-for-subscribers N`` waits for N subscribers on every topic instead (an error after
``--wait-timeout``), ``--no-wait`` starts at once, as ``ros2 bag play`` does.  A topic whose
messages were published while no one subscribed is a warning at the end, with the count.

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
from typing import Any

from knee_bringup.bagutil import BagMessage, BagStatus, check_bag, read_messages

HELP = 'publish a recorded bag (rate, loop, start offset, topics, /clock)'
#: default /clock rate of --clock without a value (ros2 bag play's default).
DEFAULT_CLOCK_HZ = 40.0
#: least depth of the replay publishers (RELIABLE).  Each is as deep as its topic has messages
#: in a pass (:func:`publisher_depth`): a RELIABLE writer overwrites the oldest message a slow
#: subscriber has not yet acknowledged once its history is full, so a shallower one lost up to
#: 80 of 294 /knee/joint_states at --rate 2 beside a busy subscriber.
QUEUE_DEPTH = 100
#: at the end, wait at most this long for the subscribers' acknowledgements, s.
ACK_TIMEOUT_S = 5.0
#: the default wait: discovery (subscribers seen and matched) unchanged for this long, s.  A new
#: participant finds one already there only at that one's next announcement, every 3 s by
#: default in Fast DDS (measured on localhost discovery: 0.2-2.6 s after rclpy.init); so the
#: wait covers one full announcement period.
DISCOVERY_QUIET_S = 3.5
#: how often the wait looks at the graph, s.
POLL_S = 0.02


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
    wait = parser.add_mutually_exclusive_group()
    wait.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                      help='start only when every topic has N subscribers (default: when every '
                           'subscriber the graph shows is matched)')
    wait.add_argument('--no-wait', action='store_true',
                      help='start at once, as ros2 bag play (subscribers still being matched '
                           'miss the first messages)')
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


def wait_for_subscribers(node: Any, pubs: Sequence[Any], timeout_s: float,
                         quiet_s: float = DISCOVERY_QUIET_S) -> list[str]:
    """Wait until every subscriber the ROS graph shows on the topics of ``pubs`` is matched by
    its publisher and the counts have not changed for ``quiet_s``; at most ``timeout_s``.

    The topics whose subscribers were still not all matched at the time limit (empty: ready).
    Volatile publishers send nothing to a subscriber not yet matched, so without this wait a
    replay started beside a running subscriber loses its first messages (all of them, at a high
    ``--rate``: a new participant may need seconds to discover the ones already there)."""
    start = time.monotonic()
    deadline = start + timeout_s
    last: tuple[tuple[int, int], ...] | None = None
    since = start
    while True:
        now = time.monotonic()
        counts = tuple((node.count_subscribers(p.topic_name), p.get_subscription_count())
                       for p in pubs)
        if counts != last:
            last, since = counts, now
        short = [p.topic_name for p, (seen, matched) in zip(pubs, counts) if matched < seen]
        if not short and now - since >= quiet_s:
            return []
        if now > deadline:
            return short
        time.sleep(POLL_S)


def publisher_depth(plan: Plan, topic: str) -> int:
    """History depth of the replay's publisher of ``topic``: every message of a pass (at least
    :data:`QUEUE_DEPTH`), so that no message is overwritten before a slow subscriber has it."""
    return max(QUEUE_DEPTH, sum(m.topic == topic for m in plan.messages))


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
        pubs = {t: node.create_publisher(
                    _message_class(ty), t,
                    QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=publisher_depth(plan, t),
                               reliability=ReliabilityPolicy.RELIABLE))
                for t, ty in plan.topics.items()}
        clock_pub = node.create_publisher(Clock, '/clock', 10) if args.clock else None
        _wait_before_start(args, node, list(pubs.values()) + ([clock_pub] if clock_pub else []))
        if args.delay:
            time.sleep(args.delay)
        print(f'knee replay: {len(plan.messages)} messages on {len(pubs)} topics from '
              f'{args.bag} at rate {args.rate:g}' + (' (loop)' if args.loop else ''),
              file=sys.stderr, flush=True)
        unheard = _play_once(plan, pubs, clock_pub, args.rate, args.clock)
        _warn_unheard(plan, unheard)
        while args.loop and plan.messages:
            _play_once(plan, pubs, clock_pub, args.rate, args.clock)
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


def _wait_before_start(args: argparse.Namespace, node: Any, waiting: list[Any]) -> None:
    """``--wait-for-subscribers N`` (an error after ``--wait-timeout``), else, unless
    ``--no-wait``, :func:`wait_for_subscribers` (a warning after ``--wait-timeout``)."""
    if args.wait_for_subscribers > 0:
        deadline = time.monotonic() + args.wait_timeout
        while any(p.get_subscription_count() < args.wait_for_subscribers for p in waiting):
            if time.monotonic() > deadline:
                short = [p.topic_name for p in waiting
                         if p.get_subscription_count() < args.wait_for_subscribers]
                raise TimeoutError(f'{args.bag}: no {args.wait_for_subscribers} subscriber(s) '
                                   f'on {short[0]} after {args.wait_timeout:g} s')
            time.sleep(POLL_S)
    elif not args.no_wait:
        short = wait_for_subscribers(node, waiting, args.wait_timeout)
        if short:
            print(f'knee replay: warning: {short[0]}: not every subscriber the graph shows was '
                  f'matched after {args.wait_timeout:g} s; starting anyway',
                  file=sys.stderr, flush=True)


def _warn_unheard(plan: Plan, unheard: dict[str, int]) -> None:
    """One warning per topic whose messages went out while it had no subscriber."""
    sent: dict[str, int] = {}
    for message in plan.messages:
        sent[message.topic] = sent.get(message.topic, 0) + 1
    for topic, count in sorted(unheard.items()):
        print(f'knee replay: warning: {topic}: {count} of {sent[topic]} messages published '
              'with no subscriber', file=sys.stderr, flush=True)


def _play_once(plan: Plan, pubs: dict, clock_pub: object, rate: float,
               clock_hz: float | None) -> dict[str, int]:
    """Publish the plan's messages on schedule (and /clock at ``clock_hz``); per topic, how many
    went out while the topic had no subscriber."""
    unheard: dict[str, int] = {}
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
        pub = pubs[message.topic]
        if pub.get_subscription_count() == 0:
            unheard[message.topic] = unheard.get(message.topic, 0) + 1
        pub.publish(message.data)
    if clock_pub is not None:
        publish_clock(time.monotonic())
    return unheard

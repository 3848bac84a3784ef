#!/usr/bin/env python3
"""What an rclpy executor costs a node of this graph: CPU per message, the two executors side by
side (``knee_model.spin``: the EventsExecutor, every node's default; rclpy's
SingleThreadedExecutor, rclpy's default and what ``rclpy.spin`` uses).

    .venv/bin/python bench/bench_executor.py [--topics 10] [--rate-hz 100] [--seconds 10]

A publisher process sends ``--topics`` JointState topics (3 joints, as the graph's) at
``--rate-hz`` each; a subscriber process per executor, spun by :func:`knee_model.spin.spin`,
takes them with a 10 ms timer beside (the controller's and the model's).  For each: messages
received per second, and the subscriber's CPU time over wall time (% of one core), measured
after a 2 s settling.  The recorder node takes about 1,000 messages/s in the 100 Hz graph, the
controller about 300 plus its timer.  The runs alternate (events, single, events, ...) so that
a change of the machine's load shows as a spread; the table gives each run.

Prints the machine first; no assertion (speed is measured here, not in tests).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from machine import describe

PUBLISHER = '''
import sys
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from knee_model.spin import spin
topics, rate = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = Node('bench_executor_pub')
pubs = [node.create_publisher(JointState, f'/bench_executor/t{i}', 100) for i in range(topics)]
def tick():
    for p in pubs:
        m = JointState()
        m.header.stamp = node.get_clock().now().to_msg()
        m.name = ['knee_flexion', 'patella_angle', 'quadriceps_length']
        m.position, m.velocity, m.effort = [0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0]
        p.publish(m)
node.create_timer(1.0 / rate, tick)
print('up', flush=True)
try:
    spin(node)
except (KeyboardInterrupt, Exception):
    pass
'''

SUBSCRIBER = '''
import sys, time
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from knee_model.spin import spin
topics, seconds = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = Node('bench_executor_sub')
count = [0]
def on_msg(msg):
    count[0] += 1
for i in range(topics):
    node.create_subscription(JointState, f'/bench_executor/t{i}', on_msg, 100)
node.create_timer(0.01, lambda: None)
settle = time.monotonic() + 2.0
ex = spin(node, until=lambda: time.monotonic() > settle)
n0, c0, t0 = count[0], time.process_time(), time.monotonic()
spin(node, until=lambda: time.monotonic() > t0 + seconds, executor=ex)
wall = time.monotonic() - t0
print((count[0] - n0) / wall, 100.0 * (time.process_time() - c0) / wall, flush=True)
'''


def run_subscriber(kind: str, topics: int, seconds: float, env: dict[str, str]) -> tuple[float, float]:
    """(messages per second, CPU % of one core) of one subscriber run with executor ``kind``."""
    res = subprocess.run([sys.executable, '-c', SUBSCRIBER, str(topics), str(seconds)],
                         env=dict(env, KNEE_EXECUTOR=kind), capture_output=True, text=True,
                         timeout=seconds + 60)
    if res.returncode != 0:
        raise SystemExit(f'subscriber ({kind}) failed: {res.stderr.strip().splitlines()[-1:]}')
    rate, cpu = res.stdout.split()
    return float(rate), float(cpu)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--topics', type=int, default=10)
    ap.add_argument('--rate-hz', type=float, default=100.0)
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--repeats', type=int, default=2)
    args = ap.parse_args()
    import rclpy
    print(f'machine: {describe({"rclpy": getattr(rclpy, "__version__", "jazzy")})}', flush=True)
    # a domain of its own, this machine only: no other graph hears the benchmark
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', '97'),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    pub = subprocess.Popen([sys.executable, '-c', PUBLISHER, str(args.topics), str(args.rate_hz)],
                           env=dict(env, KNEE_EXECUTOR='events'), stdout=subprocess.PIPE,
                           text=True)
    try:
        assert pub.stdout is not None
        pub.stdout.readline()
        sent = args.topics * args.rate_hz
        print(f'publisher: {args.topics} JointState topics x {args.rate_hz:g} Hz = {sent:g} '
              f'messages/s; subscriber: the same topics and a 10 ms timer, {args.seconds:g} s '
              'per run after 2 s settling', flush=True)
        print(f'  {"executor":<36} {"messages/s":>11} {"CPU % of a core":>16} {"us/message":>11}')
        results: dict[str, list[float]] = {'events': [], 'single': []}
        for _ in range(args.repeats):
            for kind, name in (('events', 'EventsExecutor (knee_model.spin)'),
                               ('single', 'SingleThreadedExecutor (rclpy.spin)')):
                rate, cpu = run_subscriber(kind, args.topics, args.seconds, env)
                results[kind].append(cpu)
                per = 1e4 * cpu / rate if rate > 0 else float('nan')
                print(f'  {name:<36} {rate:11.1f} {cpu:16.1f} {per:11.0f}', flush=True)
                time.sleep(0.5)
        ev, st = min(results['events']), min(results['single'])
        print(f'CPU, best run of each: EventsExecutor {ev:.1f} %, SingleThreadedExecutor '
              f'{st:.1f} %: {st / ev:.2f}x less with the EventsExecutor', flush=True)
    finally:
        pub.terminate()
        pub.wait(timeout=10)
    return 0


if __name__ == '__main__':
    sys.exit(main())

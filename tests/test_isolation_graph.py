"""A stranger on a run's domain is caught (issue 15): a node that is not part of the run and
publishes on ``/orthosis/screw_length_cmd`` or ``/mocap/vicon/joint_states`` stops ``knee
launch`` within one second, with a one-line error naming the topic and the node, exit 3, and no
run files written as if the run were complete.

Real processes on real DDS: the run is started with ``--domain D`` on a domain this test leases
(so that no other run takes it), the stranger is a separate rclpy process on the same domain.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from knee_bringup.graph_monitor import domain_is_silent
from knee_bringup.isolation import environment_domain, lease_free_domain
from knee_bringup.launcher import FOREIGN_PUBLISHER_EXIT, RUN_ERROR_FILE, bundled_input
from knee_mocap.long_walk import tile_recording

STRANGER = r'''
import sys, time
import rclpy
from rclpy.node import Node
topic, kind = sys.argv[1], sys.argv[2]
rclpy.init()
node = Node('stranger')
if kind == 'Float64':
    from std_msgs.msg import Float64 as Msg
else:
    from sensor_msgs.msg import JointState as Msg
pub = node.create_publisher(Msg, topic, 10)
print(f'stranger up {time.monotonic():.6f}', flush=True)
try:
    while rclpy.ok():
        msg = Msg()
        if kind == 'Float64':
            msg.data = 0.2
        else:
            msg.name = ['left_knee_flexion', 'left_thigh_inclination']
            msg.position = [1.0, 0.0]
        pub.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.1)
except BaseException:
    pass
'''


@pytest.fixture(scope='module')
def long_input(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bundled walk tiled 5 times (14.6 s in real time): the run outlasts the stranger."""
    return tile_recording(bundled_input(), tmp_path_factory.mktemp('walk') / 'walk5.c3d', 5)


@pytest.mark.parametrize('mode,topic,kind', [
    ('orthosis', '/orthosis/screw_length_cmd', 'Float64'),
    ('healthy', '/mocap/vicon/joint_states', 'JointState')])
def test_a_stranger_stops_the_run_within_a_second(mode: str, topic: str, kind: str,
                                                  long_input: Path, tmp_path: Path) -> None:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    lease = lease_free_domain(domain_is_silent, exclude={environment_domain()})
    env = dict(os.environ, ROS_DOMAIN_ID=str(lease.domain_id), PYTHONUNBUFFERED='1',
               ROS_LOG_DIR=str(tmp_path / 'ros_log'))
    out = tmp_path / 'run'
    launch = subprocess.Popen(
        [sys.executable, '-m', 'knee_bringup.launcher', '--mode', mode, '--realtime',
         '--input', str(long_input), '--domain', str(lease.domain_id), '--out', str(out)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    stranger = None
    lines: list[str] = []
    t_up = t_error = None
    try:
        assert launch.stdout is not None
        for line in launch.stdout:
            lines.append(line)
            if 'starting the replay' in line and stranger is None:
                time.sleep(1.0)                 # the replay is under way
                stranger = subprocess.Popen([sys.executable, '-c', STRANGER, topic, kind],
                                            env=env, stdout=subprocess.PIPE, text=True)
                assert stranger.stdout is not None
                t_up = float(stranger.stdout.readline().split()[-1])
            if 'error: foreign publisher' in line:
                t_error = time.monotonic()
        launch.wait(timeout=60)
    finally:
        if stranger is not None:
            stranger.kill()
            stranger.wait()
        if launch.poll() is None:
            launch.kill()
        lease.release()
    log = ''.join(lines)
    assert t_up is not None, log[-3000:]
    assert launch.returncode == FOREIGN_PUBLISHER_EXIT, log[-3000:]
    error = [ln for ln in lines if 'error: foreign publisher' in ln]
    assert len(error) == 1 and topic in error[0] and '/stranger' in error[0], log[-3000:]
    assert t_error is not None and t_error - t_up <= 1.0, (t_error, t_up)
    assert (out / RUN_ERROR_FILE).is_file()
    assert not (out / 'summary.json').exists() and not (out / 'timeseries.csv').exists()
    assert f'ROS domain {lease.domain_id} (given with --domain)' in log

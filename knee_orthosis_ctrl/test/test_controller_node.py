"""controller_node on real DDS: a test node closes the loop through knee_model's plant.

The test process publishes the reference (/mocap/vicon/joint_states) and the state of a real
``knee_model.plant.Plant`` (/knee/joint_states), applies the node's commands to that plant, then
sends bad messages, then stops the reference; finally SIGINT must end the node with code 0.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from knee_model.params import load_knee_params
from knee_model.plant import KNEE_JOINTS, Plant, joint_rows
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from knee_orthosis_ctrl.closed_loop import Controller, build_model
from knee_orthosis_ctrl.params import load_controller_params

RATE_HZ = 100.0


class Harness(Node):
    """Reference source + plant + command sink."""

    def __init__(self, plant: Plant) -> None:
        super().__init__('controller_node_test_harness')
        self.plant = plant
        self.mocap_pub = self.create_publisher(JointState, '/mocap/vicon/joint_states', 10)
        self.knee_pub = self.create_publisher(JointState, '/knee/joint_states', 10)
        self.commands: list[tuple[float, float]] = []
        self.references: list[tuple[float, float]] = []
        self.create_subscription(Float64, '/knee/quadriceps_length_cmd', self.on_cmd, 10)
        self.create_subscription(JointState, '/knee/reference', self.on_ref, 10)
        # the node's stamped per-step status (command_m at the step's node-clock time)
        self.statuses: list[tuple[int, float]] = []
        self.create_subscription(DiagnosticArray, '/knee/controller_status', self.on_status, 1000)
        self.t0 = time.monotonic()
        self.send_reference = True
        self.bad_messages = False
        self.log: list[tuple[float, float, float]] = []     # t, reference, knee
        self.create_timer(1.0 / RATE_HZ, self.tick)

    def reference(self, t: float) -> float:
        return 0.5 + 0.4 * math.sin(2 * math.pi * 0.25 * t)

    def on_cmd(self, msg: Float64) -> None:
        self.commands.append((time.monotonic() - self.t0, msg.data))
        self.plant.set_command(msg.data)

    def on_status(self, msg: DiagnosticArray) -> None:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        # integer nanoseconds: seconds since the epoch as a float resolve only ~0.24 us
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.statuses.append((stamp_ns, float(values['command_m'])))

    def on_ref(self, msg: JointState) -> None:
        self.references.append((time.monotonic() - self.t0, msg.position[0]))

    def js(self, names: list[str], pos: list[float], vel: list[float]) -> JointState:
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name, msg.position, msg.velocity = names, pos, vel
        return msg

    def tick(self) -> None:
        t = time.monotonic() - self.t0
        out = self.plant.advance()
        names, pos, vel, eff = joint_rows(out, KNEE_JOINTS)
        knee = self.js(names, pos, vel)
        knee.effort = eff
        self.knee_pub.publish(knee)
        if self.send_reference:
            q = self.reference(t)
            self.mocap_pub.publish(self.js(['left_knee_flexion', 'left_thigh_inclination'],
                                           [q, 0.0], [0.0, 0.0]))
            self.log.append((t, q, out['knee_flexion_rad']))
        if self.bad_messages:
            self.mocap_pub.publish(self.js(['left_knee_flexion'], [math.nan], [0.0]))
            self.mocap_pub.publish(self.js(['right_knee_flexion'], [0.3], [0.0]))
            stale = self.js(['left_knee_flexion'], [2.0], [0.0])
            stale.header.stamp.sec = 1                                   # reordered: old stamp
            self.mocap_pub.publish(stale)
            broken = JointState()
            broken.name = ['knee_flexion']                               # no positions at all
            self.knee_pub.publish(broken)


def _stop(node: Node, proc: subprocess.Popen) -> str:
    """Tear down the harness, SIGINT the controller node; its output."""
    node.destroy_node()
    rclpy.try_shutdown()
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


def spin_for(node: Node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.005)


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    log_dir = tmp_path_factory.mktemp('ros_log')
    env = dict(os.environ, ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED='1')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'knee_orthosis_ctrl.controller_node', '--ros-args',
         '-p', 'mode:=healthy', '-p', 'side:=left', '-p', 'compile:=false'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init()
    knee_params = load_knee_params()
    plant = Plant(knee_params, mode='healthy', integration_rate_hz=1000.0,
                  publish_rate_hz=RATE_HZ, initial_flexion_rad=0.5)
    node = Harness(plant)
    phases = {}
    try:
        # wait for the node's first command (MPC built, state received)
        deadline = time.monotonic() + 90.0
        while not node.commands and time.monotonic() < deadline and proc.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        phases['start'] = len(node.commands)
        node.log.clear()
        spin_for(node, 4.0)
        phases['tracking_log'] = list(node.log)
        phases['tracking_end'] = len(node.commands)
        node.bad_messages = True
        spin_for(node, 1.0)
        node.bad_messages = False
        phases['bad_end'] = len(node.commands)
        node.send_reference = False
        t_stop = time.monotonic() - node.t0
        spin_for(node, 3.0)
        phases['t_stop'] = t_stop
        phases['alive'] = proc.poll() is None
    finally:
        out = _stop(node, proc)
    phases.update(commands=node.commands, references=node.references, statuses=node.statuses,
                  output=out,
                  returncode=proc.returncode, plant=plant)
    return phases


def limits() -> tuple[float, float, float, float]:
    params = load_controller_params()
    ctrl = Controller(build_model('healthy'), params, compile=False)
    lim = ctrl.limits
    return lim.u_min_m, lim.u_max_m, lim.du_max_m_s, lim.safe_u_m


def test_node_commands_the_plant_and_the_knee_follows(run: dict) -> None:
    assert run['start'] > 0, run['output'][-3000:]
    log = np.array(run['tracking_log'])
    err = np.degrees(log[:, 2] - log[:, 1])
    # hold-last reference over DDS (a few ms of latency): the 0.25 Hz sine needs 0.63 rad/s
    assert np.sqrt(np.mean(err[100:] ** 2)) < 4.0, err
    refs = np.array([r for _, r in run['references']])
    assert np.all(np.isfinite(refs))
    assert refs.min() >= 0.1 - 1e-9 - 0.01 and refs.max() <= 0.9 + 0.01


def test_every_command_within_stroke_and_speed(run: dict) -> None:
    u_min, u_max, du_max, _ = limits()
    cmds = np.array([c for _, c in run['commands']])
    assert cmds.size > 300
    assert np.all(np.isfinite(cmds)) and cmds.min() >= u_min and cmds.max() <= u_max
    # speed: between two steps the command moves at most du_max times the node-clock time
    # between them (the stamped status of every step; a late timer tick on a loaded machine is
    # a longer step, and a message lost on the way is not a faster move)
    stamps_ns = np.array([ns for ns, _ in run['statuses']], dtype=np.int64)
    status = np.array([(0.0, u) for _, u in run['statuses']])
    assert status.shape[0] > 300
    dt = np.diff(stamps_ns - stamps_ns[0]) * 1e-9
    assert np.all(dt >= 0), status[np.argmin(dt):np.argmin(dt) + 2]
    du = np.abs(np.diff(status[:, 1]))
    excess = du - (du_max * dt * (1 + 1e-6) + 1e-12)
    k = int(np.argmax(excess))
    assert excess[k] <= 0, (f'step {k}: |du| {du[k]:.3e} m in {dt[k]:.6f} s, limit '
                            f'{du_max * dt[k]:.3e} m; rows {status[max(k - 2, 0):k + 3].tolist()}')
    # and every command the plant received is one of those stamped steps
    assert np.isin(np.round(cmds, 9), np.round(status[:, 1], 9)).mean() > 0.99


def test_bad_messages_are_dropped_and_the_node_lives_on(run: dict) -> None:
    assert run['alive'], run['output'][-3000:]
    assert run['bad_end'] > run['tracking_end']         # kept commanding during the bad burst
    assert 'dropped message' in run['output']


def test_lost_reference_holds_then_ramps_to_safe_and_says_so(run: dict) -> None:
    *_, safe_u = limits()
    out = run['output']
    assert 'supervisor: hold' in out and 'input stale' in out
    assert 'supervisor: ramp_to_safe' in out
    cmds = np.array(run['commands'])
    late = cmds[cmds[:, 0] > run['t_stop'] + 2.5, 1]
    assert late.size and np.allclose(late, safe_u, atol=1e-9)


def test_sigint_exits_zero(run: dict) -> None:
    assert run['returncode'] == 0, run['output'][-3000:]


@pytest.mark.parametrize('arg,field', [('horizon_steps:=1000', 'horizon_steps'),
                                       ('mode:=flying', 'mode')])
def test_bad_parameter_is_a_one_line_error(arg: str, field: str, tmp_path) -> None:
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path))
    res = subprocess.run([sys.executable, '-m', 'knee_orthosis_ctrl.controller_node',
                          '--ros-args', '-p', arg], env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0]
    # the node's name first, as every node (and a composed process) says it
    assert lines[0].startswith('controller_node: error: '), lines[0]


@pytest.fixture(scope='module')
def latched_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """latch_faults:=true: track, lose the reference for 1.2 s (stale, hold 0.5 s, then the ramp
    to safe latches), get it back (still latched), reset through ~/reset_faults, track again.
    The MPC is compiled (the node's default, the C library cached by the other tests): with
    latching, any solve over the 5 ms budget latches too, and the interpreted MPC crosses it on a
    loaded 2-core machine, which is not the fault this test injects."""
    from std_srvs.srv import Trigger
    log_dir = tmp_path_factory.mktemp('ros_log_latch')
    env = dict(os.environ, ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED='1')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'knee_orthosis_ctrl.controller_node', '--ros-args',
         '-p', 'mode:=healthy', '-p', 'side:=left', '-p', 'latch_faults:=true'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init()
    plant = Plant(load_knee_params(), mode='healthy', integration_rate_hz=1000.0,
                  publish_rate_hz=RATE_HZ, initial_flexion_rad=0.5)
    node = Harness(plant)
    client = node.create_client(Trigger, '/controller_node/reset_faults')
    phases: dict = {}

    def call() -> object:
        future = client.call_async(Trigger.Request())
        end = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        return future.result()
    try:
        deadline = time.monotonic() + 90.0
        while not node.commands and time.monotonic() < deadline and proc.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        assert client.wait_for_service(timeout_sec=10.0)
        spin_for(node, 2.0)
        phases['idle_reset'] = call()                   # nothing latched yet
        node.send_reference = False
        spin_for(node, 1.2)
        node.send_reference = True
        phases['t_back'] = time.monotonic() - node.t0
        spin_for(node, 2.5)
        phases['t_reset'] = time.monotonic() - node.t0
        phases['reset'] = call()
        spin_for(node, 3.0)
    finally:
        out = _stop(node, proc)
    phases.update(commands=np.array(node.commands), output=out, returncode=proc.returncode,
                  log=np.array(node.log))
    return phases


def test_latched_fault_holds_the_safe_posture_until_the_reset_service(latched_run: dict) -> None:
    *_, safe_u = limits()
    run = latched_run
    out = run['output']
    assert run['idle_reset'] is not None and not run['idle_reset'].success
    assert 'supervisor: latched' in out, out[-3000:]
    cmds = run['commands']
    # the reference is back for 2.5 s, but the latched supervisor stays at the safe command
    latched = cmds[(cmds[:, 0] > run['t_back'] + 1.5) & (cmds[:, 0] < run['t_reset']), 1]
    assert latched.size > 50 and np.allclose(latched, safe_u, atol=1e-9)
    assert run['reset'].success and 'cleared' in run['reset'].message
    assert 'supervisor: normal' in out and 'latch cleared by reset' in out
    # after the reset it commands again and the knee follows the reference
    after = cmds[cmds[:, 0] > run['t_reset'] + 1.0, 1]
    assert after.size > 50 and np.ptp(after) > 1e-3
    log = run['log']
    late = log[log[:, 0] > run['t_reset'] + 2.0]
    assert np.sqrt(np.mean(np.degrees(late[:, 2] - late[:, 1]) ** 2)) < 6.0
    assert run['returncode'] == 0, out[-3000:]

"""mocap_node on real DDS: every frame of the sample arrives in order, stamped with recording time.

The node runs as a separate process (as ``ros2 run`` starts it) on the ROS_DOMAIN_ID of the
environment; the test subscribes with RELIABLE QoS and a deep history.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from knee_mocap.accel import write_accelerometer_log
from knee_mocap.mocap_node import (
    CLOCK_TOPIC, EVENTS_TOPIC, IMU_TOPIC, VICON_TOPIC, build_streams, bundled_recording)
from knee_mocap.recording import load_recording
from knee_mocap.serial_input import format_line
from knee_mocap.virtual_imu import virtual_accelerometer_log

from conftest import PIG_WALK

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'mocap_node.yaml'
QOS = QoSProfile(depth=2000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope='module')
def ros():
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope='module')
def streams():
    return build_streams(PIG_WALK)


class Collector:
    """Subscribes to the node's topics and keeps every message."""

    def __init__(self, ctx, name: str) -> None:
        self.node = rclpy.create_node(name, context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.msgs: dict[str, list] = {VICON_TOPIC: [], IMU_TOPIC: [], EVENTS_TOPIC: [], CLOCK_TOPIC: []}
        for topic, typ in ((VICON_TOPIC, JointState), (IMU_TOPIC, JointState), (EVENTS_TOPIC, String),
                           (CLOCK_TOPIC, Clock)):
            self.node.create_subscription(typ, topic, self.msgs[topic].append, QOS)

    def spin_until(self, done, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)
            if done():
                return True
        return False

    def close(self) -> None:
        self.ex.remove_node(self.node)
        self.node.destroy_node()


def start_node(tmp_path: Path, *params: str, params_file: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    env['ROS_LOG_DIR'] = str(tmp_path / 'log')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    args = [sys.executable, '-m', 'knee_mocap.mocap_node', '--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def stop_node(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f'mocap_node did not stop on SIGINT:\n{out}')
    assert proc.returncode == 0, f'exit code {proc.returncode}:\n{out}'
    return out


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_streams_match_the_angle_core_and_the_stored_events(streams) -> None:
    from knee_mocap.angles import compute_knee_angles

    rec = load_recording(PIG_WALK)
    ka = compute_knee_angles(rec, method='pig')
    assert bundled_recording().is_file()
    assert streams.time_s.size == 293 and streams.rate_hz == 100.0
    assert streams.vicon.names == ['left_knee_flexion', 'left_thigh_inclination', 'left_hip_x', 'left_hip_y',
                                   'right_knee_flexion', 'right_thigh_inclination', 'right_hip_x',
                                   'right_hip_y', 'left_ankle_wrench', 'right_ankle_wrench']
    for j, side in ((8, 'left'), (9, 'right')):     # 1 where the frame's ankle wrench is published
        assert np.array_equal(streams.vicon.position[:, j], streams.kinetics[side].defined)
    assert np.array_equal(streams.vicon.position[:, 0], ka.flexion_rad['left'])
    assert np.array_equal(streams.vicon.velocity[:, 5], ka.thigh_rate_rad_s['right'])
    # the hip centre in the lab's sagittal plane: about 0.87 m up, always moving forward, at a
    # median 1.2 m/s (the trial's walking speed, from the marker positions themselves)
    hip = streams.vicon.position[:, 2:4]
    assert np.all((hip[:, 1] > 0.80) & (hip[:, 1] < 0.92))
    assert np.median(streams.vicon.velocity[:, 2]) == pytest.approx(1.2, abs=0.1)
    assert np.all(np.diff(hip[:, 0]) > 0)
    assert streams.vicon.valid.all() and streams.imu.valid.all()
    # the events are the ones stored in the C3D: three cycles a side (PROVENANCE.md)
    kinds = [json.loads(e)['event'] for _, e in streams.events]
    assert len(streams.events) == len(rec.events) == 12
    assert kinds.count('heel_strike') == 6 and kinds.count('toe_off') == 6
    with pytest.raises(ValueError, match='method'):
        build_streams(PIG_WALK, method='knee_o_meter')


def test_fast_replay_delivers_every_frame_in_order(ros, streams, tmp_path) -> None:
    col = Collector(ros, 'test_mocap_fast')
    proc = start_node(tmp_path, 'fast:=true', 'wait_for_subscribers:=1', 'fast_rate_hz:=400.0',
                      'qos_depth:=2000')
    try:
        n = streams.time_s.size
        ok = col.spin_until(lambda: len(col.msgs[VICON_TOPIC]) >= n, timeout_s=60.0)
        col.spin_until(lambda: False, timeout_s=0.3)        # anything extra would show up now
    finally:
        out = stop_node(proc)
        col.close()
    assert ok, f'received {[len(v) for v in col.msgs.values()]}:\n{out}'
    vic = col.msgs[VICON_TOPIC]
    assert len(vic) == n                                    # no frame lost, none repeated (no loop)
    t = np.array([stamp_s(m) for m in vic])
    assert np.allclose(t, streams.time_s, atol=1e-9)        # in order, stamped with recording time
    pos = np.array([m.position for m in vic])
    assert np.allclose(pos, streams.vicon.position, atol=1e-12)
    assert list(vic[0].name) == streams.vicon.names
    # wait_for_subscribers gates on every publisher (vicon: that many, the others: one), so the
    # first messages of the IMU, clock and events topics are not lost either
    imu = col.msgs[IMU_TOPIC]
    assert len(imu) == n
    assert np.allclose(np.array([m.position for m in imu]), streams.imu.position, atol=1e-12)
    clock = np.array([c.clock.sec + 1e-9 * c.clock.nanosec for c in col.msgs[CLOCK_TOPIC]])
    assert clock.size == n and np.allclose(clock, streams.time_s, atol=1e-9)
    events = [json.loads(m.data) for m in col.msgs[EVENTS_TOPIC]]
    expected = [json.loads(s) for _, s in streams.events]
    assert events == expected
    assert all(set(e) == {'side', 'event', 't'} for e in events)
    assert 'end of recording' in out


def test_the_replay_waits_for_the_named_node_on_every_topic(ros, streams, tmp_path) -> None:
    """``wait_for_node`` (the recorder in a launched graph): the replay starts once that node is
    matched on every topic it publishes, not only on the one ``wait_for_subscribers`` counts (a
    CI run's recorder, found on the Vicon topic first, lost 2 of 293 ``/clock`` messages).  A node
    subscribed to the Vicon stream only is waited for ``wait_for_node_timeout_s``, then named with
    each topic it lacks, and the replay goes on; a node subscribed to every topic gets all."""
    others = Collector(ros, 'test_mocap_others')       # one subscriber on every topic
    half = rclpy.create_node('half_recorder', context=ros)
    got: list = []
    half.create_subscription(JointState, VICON_TOPIC, got.append, QOS)
    others.ex.add_node(half)
    proc = start_node(tmp_path, 'fast:=true', 'wait_for_subscribers:=2', 'qos_depth:=2000',
                      'wait_for_node:=half_recorder', 'wait_for_node_timeout_s:=1.0')
    n = streams.time_s.size
    try:
        others.spin_until(lambda: len(got) >= n, timeout_s=60.0)
    finally:
        out = stop_node(proc)
        others.ex.remove_node(half)
        half.destroy_node()
        others.close()
    assert len(got) == n, out
    warning = [line for line in out.splitlines() if 'half_recorder has no matched subscription' in line]
    assert len(warning) == 1, out
    for topic in (IMU_TOPIC, EVENTS_TOPIC, CLOCK_TOPIC, '/mocap/left/ankle_wrench'):
        assert topic in warning[0], warning[0]
    assert VICON_TOPIC + ',' not in warning[0]
    # the whole recorder (this collector: every topic but the kinetics ones, which it does not take)
    col = Collector(ros, 'whole_recorder')
    proc = start_node(tmp_path, 'fast:=true', 'wait_for_subscribers:=1', 'qos_depth:=2000',
                      'wait_for_node:=whole_recorder', 'wait_for_node_timeout_s:=1.0',
                      'kinetics:=false')
    try:
        ok = col.spin_until(lambda: min(len(col.msgs[t]) for t in (VICON_TOPIC, CLOCK_TOPIC))
                            >= n, timeout_s=60.0)
    finally:
        out = stop_node(proc)
        col.close()
    assert ok and len(col.msgs[VICON_TOPIC]) == n, out
    assert 'no matched subscription' not in out, out


def test_lockstep_waits_for_each_answer_and_reports_a_missing_one(ros, streams, tmp_path) -> None:
    """Lock-step: frame k+1 only after a /knee/joint_states stamped after frame k; an answer that
    never comes is waited for lockstep_timeout_s, then reported, and the replay goes on."""
    col = Collector(ros, 'test_mocap_lockstep')
    answer = col.node.create_publisher(JointState, '/knee/joint_states', QOS)
    proc = start_node(tmp_path, 'fast:=true', 'lockstep:=true', 'wait_for_subscribers:=1',
                      'lockstep_timeout_s:=1.0')
    vic = col.msgs[VICON_TOPIC]
    answered: list[float] = []
    try:
        for k in range(4):
            assert col.spin_until(lambda: len(vic) > k, timeout_s=30.0), f'frame {k} missing'
            col.spin_until(lambda: False, timeout_s=0.3)     # no further frame without an answer
            assert len(vic) == k + 1
            msg = JointState()
            msg.header.stamp.sec = vic[-1].header.stamp.sec
            msg.header.stamp.nanosec = vic[-1].header.stamp.nanosec + 10_000_000   # 10 ms later
            msg.name = ['knee_flexion']
            msg.position = [0.0]
            answer.publish(msg)
            answered.append(stamp_s(vic[-1]))
        # frame 4 is never answered: after the timeout the replay goes on (and says so)
        assert col.spin_until(lambda: len(vic) > 5, timeout_s=30.0)
    finally:
        out = stop_node(proc)
        col.close()
    assert np.allclose([stamp_s(m) for m in vic[:6]], streams.time_s[:6], atol=1e-9)
    assert 'lock-step: no answer on /knee/joint_states for the frame at 0.040 s' in out


def test_lockstep_starts_only_when_the_answers_can_reach_it(ros, streams, tmp_path) -> None:
    """Lock-step waits for a publisher on its answer topic as well as for its subscribers:
    otherwise the plant's answer to frame 0 can go out before discovery matched the two and is
    lost, and the run stalls one lockstep timeout (the 5 s stall of issue 11)."""
    col = Collector(ros, 'test_mocap_lockstep_start')
    vic = col.msgs[VICON_TOPIC]
    proc = start_node(tmp_path, 'fast:=true', 'lockstep:=true', 'wait_for_subscribers:=1',
                      'lockstep_timeout_s:=30.0')
    try:
        # subscribed, but nobody answers yet: no frame, however long discovery has had
        col.spin_until(lambda: False, timeout_s=4.0)
        assert len(vic) == 0
        col.node.create_publisher(JointState, '/knee/joint_states', QOS)
        assert col.spin_until(lambda: len(vic) >= 1, timeout_s=30.0)
    finally:
        out = stop_node(proc)
        col.close()
    assert stamp_s(vic[0]) == pytest.approx(streams.time_s[0], abs=1e-9), out


def test_realtime_loop_keeps_time_increasing(ros, streams, tmp_path) -> None:
    col = Collector(ros, 'test_mocap_loop')
    # the shipped YAML (node_name: ros__parameters:) with command-line overrides on top
    proc = start_node(tmp_path, 'loop:=true', 'rate_factor:=8.0', 'wait_for_subscribers:=1',
                      'publish_clock:=true', 'qos_depth:=2000', 'imu_source:=none', params_file=CONFIG)
    n = streams.time_s.size
    try:
        ok = col.spin_until(lambda: len(col.msgs[VICON_TOPIC]) >= n + 50, timeout_s=60.0)
    finally:
        out = stop_node(proc)
        col.close()
    assert ok, out
    t = np.array([stamp_s(m) for m in col.msgs[VICON_TOPIC]])
    assert np.all(np.diff(t) > 0)
    # second pass: the recording's times shifted by one duration (2.93 s)
    assert t[n] == pytest.approx(streams.duration_s, abs=1e-9)
    assert col.msgs[IMU_TOPIC] == []                        # imu_source none
    assert len(col.msgs[CLOCK_TOPIC]) >= n


def test_realtime_repeat_keeps_the_recording_rate_pass_after_pass(ros, streams, tmp_path) -> None:
    """``repeat:=3`` in real time: 3 passes back to back at the recording's rate (x4 here), each
    on its own schedule -- not the next passes in one burst (issue 12: a real-time loop sent every
    pass after the first at once), then the end of the recording."""
    col = Collector(ros, 'test_mocap_repeat')
    arrivals: list[float] = []
    col.node.create_subscription(JointState, VICON_TOPIC, lambda m: arrivals.append(time.monotonic()),
                                 QOS)
    proc = start_node(tmp_path, 'repeat:=3', 'rate_factor:=4.0', 'wait_for_subscribers:=1',
                      'qos_depth:=2000', 'imu_source:=none', params_file=CONFIG)
    n = streams.time_s.size
    try:
        ok = col.spin_until(lambda: len(col.msgs[VICON_TOPIC]) >= 3 * n, timeout_s=60.0)
        col.spin_until(lambda: False, timeout_s=1.0)            # nothing more comes
    finally:
        out = stop_node(proc)
        col.close()
    assert ok, out
    assert len(col.msgs[VICON_TOPIC]) == 3 * n
    t = np.array([stamp_s(m) for m in col.msgs[VICON_TOPIC]])
    assert np.all(np.diff(t) > 0)
    assert t[2 * n] == pytest.approx(2 * streams.duration_s, abs=1e-9)
    # Each pass at 4x real time takes 2.93 s / 4 = 0.73 s of wall time.  The passes after the
    # first are measured (the first pass's arrivals can bunch while discovery settles).  The
    # defect this guards against sent a whole pass in one burst (a few ms); the arrival times are
    # the subscriber's, which on a loaded machine can lag and then catch up (one CI run saw a
    # pass take 0.85 of its schedule), so the bounds are [0.5, 2] of the schedule: wide for
    # load, still two orders of magnitude from a burst.
    per_pass = streams.duration_s / 4.0
    second, third = arrivals[2 * n - 1] - arrivals[n], arrivals[-1] - arrivals[2 * n]
    assert 0.5 * per_pass <= second <= 2.0 * per_pass, (second, third, per_pass)
    assert 0.5 * per_pass <= third <= 2.0 * per_pass, (second, third, per_pass)
    assert arrivals[-1] - arrivals[0] >= 2 * 0.65 * per_pass
    assert f'end of recording: {3 * n} frames published' in out


def test_accelerometer_log_input_publishes_imu_only(ros, tmp_path) -> None:
    rec = load_recording(PIG_WALK)
    log = virtual_accelerometer_log(rec, sides=('right',), seed=5)
    path = write_accelerometer_log(tmp_path / 'arduino_log.csv', log.time_s, log.counts, unit='counts',
                                   rate_hz=log.rate_hz, params=log.params)
    expected = build_streams(path)
    assert expected.vicon is None and expected.imu.names == ['right_knee_flexion', 'right_thigh_inclination']
    col = Collector(ros, 'test_mocap_accel')
    proc = start_node(tmp_path, f'input_file:={path}', 'fast:=true', 'fast_rate_hz:=400.0',
                      'wait_for_subscribers:=1', 'qos_depth:=2000')
    try:
        # wait_for_subscribers counts the imu topic when there is no marker stream
        ok = col.spin_until(lambda: len(col.msgs[IMU_TOPIC]) >= rec.n_frames, timeout_s=60.0)
    finally:
        out = stop_node(proc)
        col.close()
    assert ok, out
    got = np.array([m.position for m in col.msgs[IMU_TOPIC]])
    assert np.allclose(got, expected.imu.position, atol=1e-12)
    assert col.msgs[VICON_TOPIC] == []


def test_live_serial_input_over_a_pty(ros, tmp_path) -> None:
    master, slave = os.openpty()
    port = os.ttyname(slave)
    col = Collector(ros, 'test_mocap_serial')
    proc = start_node(tmp_path, f'serial_port:={port}', "sides:=['right']")
    os.set_blocking(master, False)     # never block on a full pty buffer before the node reads
    try:
        assert col.spin_until(lambda: col.node.count_publishers(IMU_TOPIC) >= 1, timeout_s=30.0)
        # a leg standing still: thigh and shank vertical (+1 g on y): 512, 614, 512 counts.  The
        # port may still be opening (pyserial flushes its input then), so keep streaming.
        ok, k, end = False, 0, time.monotonic() + 30.0
        while not ok and time.monotonic() < end:
            chunk = ''.join(format_line(10 * (k + i), [[512, 614, 512], [512, 614, 512]]) for i in range(5))
            try:
                os.write(master, (chunk + ('garbage line\r\n' if k % 50 == 0 else '')).encode())
            except BlockingIOError:
                pass
            k += 5
            ok = col.spin_until(lambda: len(col.msgs[IMU_TOPIC]) >= 100, timeout_s=0.05)
    finally:
        out = stop_node(proc)
        col.close()
        os.close(master)
        os.close(slave)
    assert ok, out
    last = col.msgs[IMU_TOPIC][-1]
    assert list(last.name) == ['right_knee_flexion', 'right_thigh_inclination']
    assert abs(last.position[0]) < np.deg2rad(0.5) and abs(last.position[1]) < np.deg2rad(0.5)
    assert 'bad serial lines' in out


@pytest.mark.parametrize(('param', 'needle'), [
    ('input_file:={tmp}/nope.c3d', 'nope.c3d'),
    ('rate_factor:=1000.0', 'rate_factor'),
    ("method:='knee_o_meter'", 'knee_o_meter'),
])
def test_bad_file_or_parameter_is_a_one_line_error(tmp_path, param: str, needle: str) -> None:
    proc = start_node(tmp_path, param.format(tmp=tmp_path))
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2, out
    assert needle in out and 'Traceback' not in out
    assert len([ln for ln in out.splitlines() if ln.startswith('mocap_node: error: ')]) == 1


def test_still_calibration_of_an_accelerometer_log_zeroes_standing(tmp_path) -> None:
    from knee_mocap.accel import STANDARD_GRAVITY_M_S2, AccelerometerParams, Calibration, m_s2_to_counts

    p = AccelerometerParams()
    t = np.arange(0, 4, 0.01)
    f = np.tile([0.0, STANDARD_GRAVITY_M_S2, 0.0], (t.size, 1))        # standing still, leg vertical
    rng = np.random.default_rng(8)
    thigh = m_s2_to_counts(f, p, rng=rng, calibration=Calibration(np.array([524.0, 508.0, 512.0]),
                                                                  np.full(3, p.counts_per_g)))
    shank = m_s2_to_counts(f, p, rng=rng, calibration=Calibration(np.array([503.0, 515.0, 512.0]),
                                                                  np.full(3, p.counts_per_g)))
    path = write_accelerometer_log(tmp_path / 'standing.csv', t, {'thigh': thigh, 'shank': shank},
                                   unit='counts', rate_hz=100.0)
    raw = build_streams(path, sides=['left'])
    cal = build_streams(path, sides=['left'], imu_calibrate_still=True)
    # offsets of +12/-9 counts tilt the two sensors by ~+6.7/-5.0 deg: ~11.7 deg of false flexion
    assert np.rad2deg(np.median(raw.imu.position[:, 0])) == pytest.approx(11.7, abs=1.0)
    assert abs(np.rad2deg(np.median(cal.imu.position[:, 0]))) < 0.5


def test_markers_without_plug_in_gait_set_still_publish_vicon(tmp_path) -> None:
    """A file with trochanter markers instead of the pelvis: three-point angles, no virtual IMU."""
    import ezc3d

    c = ezc3d.c3d(str(PIG_WALK))
    labels = list(c['parameters']['POINT']['LABELS']['value'])
    for old, new in (('LASI', 'LHIP'), ('RASI', 'RHIP')):
        labels[labels.index(old)] = new
    c['parameters']['POINT']['LABELS']['value'] = labels
    path = tmp_path / 'no_pelvis.c3d'
    c.write(str(path))
    s = build_streams(path, method='three_point')
    assert s.vicon is not None and s.vicon.valid.mean() > 0.9
    # two notes, each naming what is missing: the virtual IMU and the kinetics both need the pelvis
    assert s.imu is None and not s.kinetics and len(s.notes) == 2
    imu_note, kinetics_note = s.notes
    assert imu_note.startswith('no virtual IMU stream')
    assert "marker 'LASI'" in imu_note or "marker 'RASI'" in imu_note
    assert kinetics_note.startswith('no kinetics topics') and "marker 'LASI'" in kinetics_note


def test_kinetics_topics_carry_the_ground_and_ankle_loads(ros, streams, tmp_path) -> None:
    """Real DDS: per side, /mocap/<side>/ground_wrench, cop and ankle_wrench carry the loads of
    knee_mocap.kinetics in the contract's frames; frames with unknown loads carry none."""
    from geometry_msgs.msg import PointStamped, WrenchStamped

    from knee_mocap.topics import KINETICS_TOPICS

    col = Collector(ros, 'test_mocap_kinetics')
    got: dict[str, list] = {}
    for side in ('left', 'right'):
        for name, topic in KINETICS_TOPICS.items():
            t = topic.format(side=side)
            got[t] = []
            col.node.create_subscription(PointStamped if name == 'cop' else WrenchStamped, t,
                                         got[t].append, QOS)
    # wait_for_node: the replay starts once this collector shows a subscription on every topic
    # (matching the Vicon one first and the wrenches later lost the first 2 of 167 in a CI run)
    proc = start_node(tmp_path, 'fast:=true', 'fast_rate_hz:=400.0', 'wait_for_subscribers:=1',
                      'qos_depth:=2000', 'imu_source:=none', 'wait_for_node:=test_mocap_kinetics')
    n = streams.time_s.size
    left = streams.kinetics['left']
    try:
        ok = col.spin_until(lambda: len(col.msgs[VICON_TOPIC]) >= n
                            and len(got['/mocap/left/ankle_wrench']) >= int(left.defined.sum()),
                            timeout_s=60.0)
        col.spin_until(lambda: False, timeout_s=0.5)
    finally:
        out = stop_node(proc)
        col.close()
    assert ok, out
    for side in ('left', 'right'):
        ks = streams.kinetics[side]
        wrenches = got[f'/mocap/{side}/ground_wrench']
        assert len(wrenches) == int(ks.defined.sum())
        assert len(got[f'/mocap/{side}/cop']) == int(ks.loaded.sum())
        assert {m.header.frame_id for m in wrenches} == {'lab'}
        assert {m.header.frame_id for m in got[f'/mocap/{side}/ankle_wrench']} == {f'{side}_shank'}
        f = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for m in wrenches])
        assert np.allclose(f, ks.ground_force_n[ks.defined], atol=1e-9)
        # walking: vertical (y) ground reaction above body weight (74 kg) at its peak, zero in swing
        assert f[:, 1].max() / (74.0 * 9.80665) == pytest.approx(1.14, abs=0.05)
        assert np.all(f[~ks.loaded[ks.defined]] == 0.0)
        # the foot pushes the shank up (+y, proximal) while it stands on the plate
        a = np.array([m.wrench.force.y for m in got[f'/mocap/{side}/ankle_wrench']])
        assert np.median(a[ks.loaded[ks.defined]]) > 400.0
        stamps = np.array([stamp_s(m) for m in wrenches])
        assert np.allclose(stamps, streams.time_s[ks.defined], atol=1e-6)
        # the Vicon frames say which of them have an ankle wrench: exactly those that got one
        # (a lock-step plant waits for it there and nowhere else)
        vic = col.msgs[VICON_TOPIC]
        row = list(vic[0].name).index(f'{side}_ankle_wrench')
        flagged = {round(stamp_s(m), 6) for m in vic if m.position[row] == 1.0}
        ankle = {round(stamp_s(m), 6) for m in got[f'/mocap/{side}/ankle_wrench']}
        assert flagged == ankle and 0 < len(ankle) < n
        assert {m.position[row] for m in vic} == {0.0, 1.0}

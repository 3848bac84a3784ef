"""``knee_model model_node``: the knee (healthy) or knee + orthosis plant on the ROS graph.

Thin shell around :class:`knee_model.plant.Plant` (CONTRACT.md):

* subscribes ``/mocap/vicon/joint_states`` (``<side>_thigh_inclination`` -> the femur-motion
  signals of :mod:`knee_model.inputs` through :class:`knee_model.plant.ThighInput` and
  ``Plant.set_inputs``; without it the femur stays vertical and fixed), and the command:
  ``/knee/quadriceps_length_cmd`` (healthy) or ``/orthosis/screw_length_cmd`` (orthosis),
  std_msgs/Float64, metres;
* integrates at ``integration_rate_hz`` (RK4; the steps of one publish period in one compiled
  call) and publishes ``/knee/joint_states`` (and ``/orthosis/joint_states`` in orthosis mode) at
  ``publish_rate_hz``, stamped with the plant's time: each timer callback integrates whole publish
  periods up to the node clock (``use_sim_time`` works; the plant never lags the clock);
* ``lockstep: true`` (the fast replay of ``knee launch``, docs/graph.md): no timer.  The first
  measured frame starts the plant at rest at its ``<side>_knee_flexion`` (clamped to
  [``initial_flexion_min_rad``, ``initial_flexion_max_rad``]) at the frame's time and publishes
  that state; each command then integrates one publish period (= the controller's period) with
  the thigh samples stamped up to the period's start, as ``knee simulate`` does, and publishes
  the state at its end.

A NaN, infinite or out-of-range command is rejected with a throttled warning and the last valid
one is kept.  Every :class:`knee_model.params.KneeParams` field is a ROS parameter too (same
name, descriptor with its range), so a ``model_node: ros__parameters:`` YAML configures both.
"""
from __future__ import annotations

import math
import sys
from typing import Any

from knee_model.params import PARAMETER_SPECS, default_params, params_from_mapping
from knee_model.plant import KNEE_JOINTS, MODES, ORTHOSIS_JOINTS, SIDES, Plant, ThighInput, joint_rows

NODE_NAME = 'model_node'
KNEE_TOPIC = '/knee/joint_states'
ORTHOSIS_TOPIC = '/orthosis/joint_states'
VICON_TOPIC = '/mocap/vicon/joint_states'
QUAD_CMD_TOPIC = '/knee/quadriceps_length_cmd'
SCREW_CMD_TOPIC = '/orthosis/screw_length_cmd'
#: addition to the contract (docs/graph.md): the plant's validity (knee_model.validity), a
#: diagnostic_msgs/DiagnosticArray stamped with plant time, published when the count of invalid
#: samples changes and at least once per second of plant time; keys in MODEL_STATUS_KEYS.
MODEL_STATUS_TOPIC = '/knee/model_status'
MODEL_STATUS_KEYS = ('model_validity_violations', 'model_validity_first_s',
                     'model_validity_first_reason', 'sample_valid', 'commands_rejected')
#: the longest plant time between two model status messages (ns).
MODEL_STATUS_PERIOD_NS = 1_000_000_000

#: node parameters: name -> (default, description, (min, max) or choices)
NODE_PARAMETERS: dict[str, tuple[Any, str, Any]] = {
    'mode': ('healthy', 'healthy: quadriceps drives the knee; orthosis: passive knee moved by the orthosis', MODES),
    'side': ('right', 'side whose thigh inclination (from /mocap/vicon/joint_states) moves the femur', SIDES),
    'integration_rate_hz': (1000.0, 'internal RK4 rate, Hz', (50.0, 20000.0)),
    'publish_rate_hz': (250.0, 'rate of /knee/joint_states, Hz', (1.0, 2000.0)),
    'initial_flexion_rad': (0.0873, 'knee flexion at start, held statically, rad', (-0.17, 2.09)),
    'thigh_filter_cutoff_hz': (8.0, 'low-pass cutoff of the differentiated thigh acceleration, Hz', (0.5, 40.0)),
    'thigh_stream_rate_hz': (100.0, 'nominal rate of the thigh stream (filter design), Hz', (10.0, 2000.0)),
    'lockstep': (False, 'one publish period per command, from the first measured frame (fast replay)', None),
    'initial_flexion_min_rad': (-0.17, 'lockstep: lower clamp of the initial flexion from the first frame, rad',
                                (-0.5, 2.5)),
    'initial_flexion_max_rad': (2.09, 'lockstep: upper clamp of the initial flexion from the first frame, rad',
                                (-0.5, 2.5)),
    'max_catch_up_periods': (50, 'timer mode: most publish periods integrated per callback (clock jumps)',
                             (1, 100000)),
    'compile_plant': (True, 'compile the plant step to C (cached; VM until the build is ready)', None),
}


def _descriptor(description: str, bounds: Any, floating: bool) -> Any:
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    d = ParameterDescriptor(description=description)
    if isinstance(bounds, tuple) and len(bounds) == 2 and all(isinstance(b, (int, float)) for b in bounds):
        if floating:
            d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]), to_value=float(bounds[1]),
                                                         step=0.0)]
        else:
            d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
    elif isinstance(bounds, tuple):
        d.additional_constraints = f"one of: {', '.join(bounds)}"
    return d


def make_node_class() -> type:
    """Build the rclpy node class (rclpy imported here, not at module import)."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rclpy.time import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    class ModelNode(Node):
        def __init__(self, **node_kwargs: Any) -> None:
            super().__init__(NODE_NAME, **node_kwargs)
            for name, (default, desc, bounds) in NODE_PARAMETERS.items():
                self.declare_parameter(name, default, _descriptor(desc, bounds, isinstance(default, float)))
            base = default_params()
            for name, spec in PARAMETER_SPECS.items():
                self.declare_parameter(name, float(getattr(base, name)),
                                       _descriptor(spec.description, (spec.min_value, spec.max_value), True))
            gp = lambda n: self.get_parameter(n).value  # noqa: E731
            mode, side = str(gp('mode')), str(gp('side'))
            if mode not in MODES:
                raise ValueError(f"parameter 'mode': '{mode}' not one of {', '.join(MODES)}")
            if side not in SIDES:
                raise ValueError(f"parameter 'side': '{side}' not one of {', '.join(SIDES)}")
            params = params_from_mapping({n: gp(n) for n in PARAMETER_SPECS}, 'model_node parameters', base)
            self.mode, self.side = mode, side
            self.plant = Plant(params, mode, float(gp('integration_rate_hz')), float(gp('publish_rate_hz')),
                               float(gp('initial_flexion_rad')), compile_c=bool(gp('compile_plant')))
            self.thigh = ThighInput(float(gp('thigh_filter_cutoff_hz')), float(gp('thigh_stream_rate_hz')))
            self._thigh_name = f'{side}_thigh_inclination'
            self.pub_knee = self.create_publisher(JointState, KNEE_TOPIC, 10)
            self.pub_orth = self.create_publisher(JointState, ORTHOSIS_TOPIC, 10) if mode == 'orthosis' else None
            self.pub_status = self.create_publisher(DiagnosticArray, MODEL_STATUS_TOPIC, 10)
            self._status_sent: tuple[int, int] | None = None     # (violations, stamp ns)
            cmd_topic = QUAD_CMD_TOPIC if mode == 'healthy' else SCREW_CMD_TOPIC
            self.create_subscription(Float64, cmd_topic, self._on_command, 10)
            # lock-step: a lost frame would stall the chain (the mocap publisher is RELIABLE)
            vicon_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE) \
                if bool(gp('lockstep')) else qos_profile_sensor_data
            self.create_subscription(JointState, VICON_TOPIC, self._on_vicon, vicon_qos)
            self.commands_rejected = 0
            self.lockstep = bool(gp('lockstep'))
            self._q0_range = (float(gp('initial_flexion_min_rad')), float(gp('initial_flexion_max_rad')))
            self._max_catch_up = int(gp('max_catch_up_periods'))
            self._period_ns = int(round(self.plant.substeps * self.plant.dt_s * 1e9))
            self._t0_ns: int | None = None      # plant time 0 on the node clock
            self._periods = 0                    # publish periods integrated since then
            self._frames: list[tuple[int, float, float | None]] = []   # lockstep: (stamp ns, angle, rate)
            self._command_pending = False
            self.timer = None
            if not self.lockstep:
                self.timer = self.create_timer(self.plant.substeps * self.plant.dt_s, self._on_timer)
            self.get_logger().info(
                f'{mode} mode, {self.plant.substeps} RK4 steps of {self.plant.dt_s * 1e3:.3f} ms per '
                f'publish, input {cmd_topic} in [{self.plant.u_min:.4f}, {self.plant.u_max:.4f}] m, femur '
                f'from {VICON_TOPIC} {self._thigh_name}')

        def _on_command(self, msg: Float64) -> None:
            check = self.plant.set_command(msg.data)
            if not check.accepted:
                self.commands_rejected += 1
                self.get_logger().warn(f'rejected: {check.reason}; keeping {self.plant.u[0]:.4f} m',
                                       throttle_duration_sec=1.0)
            if self.lockstep and self._t0_ns is not None:
                self._command_pending = True     # a rejected command still ends the tick (last kept)
                self._lockstep_advance()

        def _plant_stamp_ns(self) -> int:
            assert self._t0_ns is not None      # callers run once the plant has started
            return int(self._t0_ns) + self._periods * self._period_ns

        def _lockstep_advance(self) -> None:
            """Integrate one period once its command and the frame at its start are in."""
            start = self._plant_stamp_ns()
            if not self._command_pending or not self._frames or self._frames[-1][0] < start:
                return
            while self._frames and self._frames[0][0] <= start:
                t_ns, angle, rate = self._frames.pop(0)
                if self.thigh.update(t_ns * 1e-9, angle, rate):
                    self.plant.set_inputs(self.thigh.values)
            self._command_pending = False
            self._step_and_publish(1)

        def _lockstep_first_frame(self, msg: JointState, t_ns: int) -> None:
            try:
                q0 = float(msg.position[list(msg.name).index(f'{self.side}_knee_flexion')])
            except (ValueError, IndexError):
                q0 = math.nan
            if not math.isfinite(q0):
                self.get_logger().warn(f'first frame without {self.side}_knee_flexion: starting at the '
                                       'initial_flexion_rad parameter', throttle_duration_sec=5.0)
                q0 = float(self.get_parameter('initial_flexion_rad').value)
            q0 = min(max(q0, self._q0_range[0]), self._q0_range[1])
            self.plant.reset(q0, 0.0)
            self._t0_ns, self._periods = t_ns, 0
            self.get_logger().info(f'lockstep: plant at rest at {math.degrees(q0):.2f} deg at t = {t_ns * 1e-9:.3f} s')
            self._publish_state(self.plant.outputs)

        def _on_vicon(self, msg: JointState) -> None:
            try:
                i = list(msg.name).index(self._thigh_name)
                angle = float(msg.position[i])
                rate = float(msg.velocity[i]) if len(msg.velocity) > i else None
            except (ValueError, IndexError):
                return
            t_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            t = t_ns * 1e-9
            if self.lockstep:
                if not (math.isfinite(angle) and (rate is None or math.isfinite(rate))) or (
                        self._frames and t_ns <= self._frames[-1][0]):
                    self.get_logger().warn(f'rejected {self._thigh_name} sample (not finite or out of order)',
                                           throttle_duration_sec=1.0)
                    return
                self._frames.append((t_ns, angle, rate))
                if self._t0_ns is None:
                    self._lockstep_first_frame(msg, t_ns)
                self._lockstep_advance()
                return
            if not self.thigh.update(t, angle, rate):
                self.get_logger().warn(f'rejected {self._thigh_name} sample (not finite or out of order)',
                                       throttle_duration_sec=1.0)
                return
            self.plant.set_inputs(self.thigh.values)

        def _publish(self, pub: Any, rows: Any, out: dict[str, float], stamp: Any) -> None:
            names, pos, vel, eff = joint_rows(out, rows)
            msg = JointState()
            msg.header.stamp = stamp
            msg.name, msg.position, msg.velocity, msg.effort = names, pos, vel, eff
            pub.publish(msg)

        def _publish_state(self, out: dict[str, float]) -> None:
            stamp_ns = self._plant_stamp_ns()
            stamp = Time(nanoseconds=stamp_ns).to_msg()
            self._publish(self.pub_knee, KNEE_JOINTS, out, stamp)
            if self.pub_orth is not None:
                self._publish(self.pub_orth, ORTHOSIS_JOINTS, out, stamp)
            self._publish_model_status(stamp_ns, stamp)

        def _publish_model_status(self, stamp_ns: int, stamp: Any) -> None:
            """``/knee/model_status`` when the violation count changed, or a second after the
            last one (plant time)."""
            v = self.plant.validity
            sent = self._status_sent
            if sent is not None and sent[0] == v.violations and \
                    stamp_ns - sent[1] < MODEL_STATUS_PERIOD_NS:
                return
            if sent is None or sent[0] != v.violations:
                if v.violations and (sent is None or sent[0] == 0):
                    self.get_logger().warn(f'model validity: {v.first_reason} at plant time '
                                           f'{v.first_time_s:.3f} s (counted, not reported as a load)')
            self._status_sent = (v.violations, stamp_ns)
            first = '' if v.first_time_s is None else f'{v.first_time_s:.9g}'
            values = (str(v.violations), first, v.first_reason, str(int(self.plant.valid)),
                      str(self.commands_rejected))
            diag = DiagnosticArray()
            diag.header.stamp = stamp
            diag.status = [DiagnosticStatus(
                level=DiagnosticStatus.OK if self.plant.valid else DiagnosticStatus.WARN,
                name='model_node', message=v.first_reason or 'valid',
                values=[KeyValue(key=k, value=val) for k, val in zip(MODEL_STATUS_KEYS, values)])]
            self.pub_status.publish(diag)

        def _step_and_publish(self, periods: int) -> None:
            out = None
            for _ in range(periods):
                try:
                    out = self.plant.advance()
                except (ValueError, RuntimeError) as exc:
                    self.get_logger().error(f'plant step failed ({exc}); holding the state',
                                            throttle_duration_sec=1.0)
                    break
                self._periods += 1
            if out is not None:
                self._publish_state(out)

        def _on_timer(self) -> None:
            if not self.context.ok():
                return                          # shutting down (SIGINT): nothing to publish to
            now = self.get_clock().now().nanoseconds
            if self._t0_ns is None or now < self._plant_stamp_ns() - self._period_ns:
                self._t0_ns, self._periods = now, 0          # start (or the clock went back)
                return
            due = (now - self._plant_stamp_ns()) // self._period_ns
            if due <= 0:
                return
            if due > self._max_catch_up:
                self.get_logger().warn(f'clock {due} periods ahead of the plant; integrating '
                                       f'{self._max_catch_up}', throttle_duration_sec=2.0)
                due = self._max_catch_up
            self._step_and_publish(int(due))

    return ModelNode


def main(args: list[str] | None = None) -> None:
    """Entry point: run until SIGINT, exit 0 (bad parameters: one line, exit 2)."""
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy._rclpy_pybind11 import RCLError

    rclpy.init(args=args)
    node = None
    try:
        node = make_node_class()()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():                         # a real failure, not the shutdown race
            raise
    except (ValueError, OSError, ParameterException) as exc:
        print(f'model_node: {" ".join(str(exc).split())}', file=sys.stderr)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        sys.exit(2)
    if node is not None:
        node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()

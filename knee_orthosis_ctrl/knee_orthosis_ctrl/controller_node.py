"""``knee_orthosis_ctrl controller_node``: the MPC controller in the ROS graph (a thin shell).

Subscribes (docs/contract.md):

* ``/mocap/vicon/joint_states`` (sensor_msgs/JointState): the reference, ``<side>_knee_flexion``
  and ``<side>_thigh_inclination`` (position, velocity) - held over the horizon (live stream),
* ``/knee/joint_states`` and, in orthosis and assist mode, ``/orthosis/joint_states``: the
  state feedback.

Publishes ``/knee/quadriceps_length_cmd`` (healthy) or ``/orthosis/screw_length_cmd`` (orthosis)
(std_msgs/Float64, m) and ``/knee/reference`` (sensor_msgs/JointState ``knee_flexion``: the ROM-
limited reference the controller tracks) at ``rate_hz`` on the node clock (``use_sim_time``
works), and ``/knee/controller_status`` (diagnostic_msgs/DiagnosticArray, one per step, stamped
with the step's time: command, solve time, solver ok, supervisor state, out-of-limits; an
addition to the contract, docs/graph.md).  ``lockstep: true`` (the fast replay of ``knee
launch``) steps once per state message at its stamp instead of on the timer, and
``reference_file`` previews a known recording as ``knee simulate`` does (docs/graph.md);
``stance: true`` previews its foot's load and hip motion too, with the footless knee, as
``knee simulate --stance``.

All computation is in :class:`knee_orthosis_ctrl.closed_loop.Controller` (the same class the
offline ``knee simulate`` runs).  Bad messages (missing joints, NaN, reordered stamps) are
dropped with a throttled warning; the supervisor holds and then ramps to the safe posture when
the reference or the state goes stale and says so in the log.  No command is published before
the first state message (the actuator position is unknown until then).  The MPC (with its C
compilation, cached on disk) is built in a background thread, so the node is up at once.
"""
from __future__ import annotations

import gc
import math
import sys
import threading
from typing import Any

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.exceptions import InvalidParameterValueException
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from knee_model.plant import COMMAND_TOPIC, fits_orthosis
from knee_model.spin import declare_priority, spin
from knee_orthosis_ctrl.closed_loop import (Controller, KNEE_JOINT, build_model,
                                            initial_set_point, next_step_time,
                                            stamp_time_s)
from knee_orthosis_ctrl.params import (PARAMETER_SPECS, ControllerParams, load_controller_params,
                                       params_from_mapping)
from knee_orthosis_ctrl.supervisor import SupervisorEvent, SupervisorState

#: joint-state row holding the actuator's measured set-point variable per mode.
ACTUATOR_JOINT = {'healthy': ('knee', 'quadriceps'), 'orthosis': ('orthosis', 'ball_screw'),
                  'assist': ('orthosis', 'ball_screw')}
MOCAP_TOPIC = '/mocap/vicon/joint_states'
KNEE_TOPIC = '/knee/joint_states'
ORTHOSIS_TOPIC = '/orthosis/joint_states'
REFERENCE_TOPIC = '/knee/reference'
#: addition to the contract (docs/graph.md): one stamped status per controller step
#: (diagnostic_msgs/DiagnosticArray, stamp = the step's time; keys in STATUS_KEYS).
STATUS_TOPIC = '/knee/controller_status'
#: service (std_srvs/Trigger) that clears a latched fault (``latch_faults: true``).
RESET_SERVICE = '~/reset_faults'
STATUS_KEYS = ('command_m', 'solve_time_ms', 'solver_ok', 'status', 'supervisor_state',
               'out_of_limits', 'binding', 'supervisor_reason', 'prepare_time_ms',
               'prepared_ahead')


def _descriptor(name: str, value: Any) -> ParameterDescriptor:
    spec = PARAMETER_SPECS[name]
    desc = ParameterDescriptor(description=spec.description)
    if isinstance(value, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(value, str):
        desc.type = ParameterType.PARAMETER_STRING
        if spec.choices:
            desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    elif isinstance(value, int):
        assert spec.min_value is not None and spec.max_value is not None, name
        desc.type = ParameterType.PARAMETER_INTEGER
        desc.integer_range = [IntegerRange(from_value=int(spec.min_value),
                                           to_value=int(spec.max_value), step=1)]
    else:
        assert spec.min_value is not None and spec.max_value is not None, name
        desc.type = ParameterType.PARAMETER_DOUBLE
        desc.floating_point_range = [FloatingPointRange(from_value=float(spec.min_value),
                                                        to_value=float(spec.max_value),
                                                        step=0.0)]
    return desc


def _rows(msg: JointState) -> dict[str, tuple[float, float]]:
    """name -> (position, velocity); velocity NaN where absent."""
    out = {}
    for i, name in enumerate(msg.name):
        pos = msg.position[i] if i < len(msg.position) else math.nan
        vel = msg.velocity[i] if i < len(msg.velocity) else math.nan
        out[name] = (float(pos), float(vel))
    return out


class ControllerNode(Node):
    """Thin ROS shell around :class:`Controller`."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__('controller_node', **node_kwargs)
        declare_priority(self)
        defaults = load_controller_params().as_dict()
        for name, value in defaults.items():
            self.declare_parameter(name, value, _descriptor(name, value))
        self.declare_parameter('model_params_file', '', ParameterDescriptor(
            description='YAML with model_node ros__parameters for the prediction model (empty: '
                        'the knee_model defaults, the same the model node loads)',
            type=ParameterType.PARAMETER_STRING))
        self.declare_parameter('compile', True, ParameterDescriptor(
            description='compile the MPC functions to C (cached on disk); false: casadi VM',
            type=ParameterType.PARAMETER_BOOL))
        self.declare_parameter('lockstep', False, ParameterDescriptor(
            description='step once per state message, at its stamp, instead of on the timer '
                        '(fast replay: deterministic, equal to knee simulate; no solve timeout)',
            type=ParameterType.PARAMETER_BOOL))
        self.declare_parameter('reference_file', '', ParameterDescriptor(
            description="recording previewed as the reference over the horizon, as knee "
                        "simulate does (a replay of a known file); '' = the live mocap stream, "
                        'held over the horizon',
            type=ParameterType.PARAMETER_STRING))
        self.declare_parameter('reference_repeat', 1, ParameterDescriptor(
            description='the reference_file recording is replayed this many times back to back '
                        '(the preview wraps around it, as the mocap node repeat)',
            type=ParameterType.PARAMETER_INTEGER,
            integer_range=[IntegerRange(from_value=1, to_value=1000000, step=1)]))
        self.declare_parameter('stance', False, ParameterDescriptor(
            description="the foot's load at the ankle and the hip's motion in the prediction "
                        "(issue 9: the model's knee without its foot, the reference_file's "
                        'kinetics and hip centre previewed, as knee simulate --stance); the '
                        'model node must run with stance too',
            type=ParameterType.PARAMETER_BOOL))
        values = {n: self.get_parameter(n).value for n in defaults}
        self.params: ControllerParams = params_from_mapping(values, source='controller_node')
        p = self.params
        self.mode = p.mode
        self.side = p.side
        self._lock = threading.Lock()
        self.controller: Controller | None = None
        self._knee: dict[str, tuple[float, float]] | None = None
        self._orthosis: dict[str, tuple[float, float]] | None = None
        self._stamp = {MOCAP_TOPIC: -math.inf, KNEE_TOPIC: -math.inf, ORTHOSIS_TOPIC: -math.inf}
        self._started = False
        self.rejected = 0
        self.lockstep = bool(self.get_parameter('lockstep').value)
        self.stance = bool(self.get_parameter('stance').value)
        # time origin of the node's float seconds: 0 on sim time (the recording's), which lock-step
        # compares with knee simulate; the node's start on wall time, where seconds since the
        # epoch as a float resolve only ~0.24 us and the speed limit must hold on the stamps
        on_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._origin_ns = (0 if self.lockstep or on_sim_time
                           else self.get_clock().now().nanoseconds)
        self._state_stamp: dict[str, float] = {}
        self._last_step_t = -math.inf
        self.cmd_pub = self.create_publisher(Float64, COMMAND_TOPIC[self.mode], 10)
        self.ref_pub = self.create_publisher(JointState, REFERENCE_TOPIC, 10)
        self.status_pub = self.create_publisher(DiagnosticArray, STATUS_TOPIC, 10)
        # lock-step: a lost state would stall the chain, so the states are RELIABLE there
        state_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE) \
            if self.lockstep else qos_profile_sensor_data
        self.create_subscription(JointState, MOCAP_TOPIC, self.on_mocap, qos_profile_sensor_data)
        self.create_subscription(JointState, KNEE_TOPIC, self.on_knee, state_qos)
        if fits_orthosis(self.mode):
            self.create_subscription(JointState, ORTHOSIS_TOPIC, self.on_orthosis, state_qos)
        self.timer = None if self.lockstep else self.create_timer(p.dt_s, self.on_timer)
        self.create_service(Trigger, RESET_SERVICE, self.on_reset_faults)
        model_file = self.get_parameter('model_params_file').value or None
        compile_c = bool(self.get_parameter('compile').value)
        ref_file = str(self.get_parameter('reference_file').value)
        self._builder = threading.Thread(target=self._build,
                                         args=(model_file, compile_c, ref_file or None),
                                         daemon=True, name='mpc-build')
        self._builder.start()
        self.get_logger().info(
            f'{self.mode} mode, {self.side} knee, {p.rate_hz:g} Hz, horizon {p.horizon_steps}: '
            f'commands on {COMMAND_TOPIC[self.mode]}{"; stance inputs" if self.stance else ""}; '
            'building the MPC')

    # -- set-up ---------------------------------------------------------------------------------
    def _recorded_reference(self, path: str) -> Any:
        """The preview reference of a recording, built as ``knee simulate`` builds it
        (``closed_loop.recorded_reference``; with ``stance``, the recording's kinetics and hip
        motion as well)."""
        from knee_mocap.angles import compute_knee_angles
        from knee_mocap.recording import load_recording
        from knee_orthosis_ctrl.closed_loop import recorded_reference
        from knee_orthosis_ctrl.reference import RomLimits
        rec = load_recording(path)
        angles = compute_knee_angles(rec)
        if self.side not in angles.sides:
            raise ValueError(f'{path}: side {self.side!r} not in the recording')
        rom = RomLimits(self.params.rom_min_rad, self.params.rom_max_rad)
        reference = recorded_reference(rec, angles, self.side, rom, self.stance, source=path,
                                       intent=self.mode == 'assist')
        reference.repeat = int(self.get_parameter('reference_repeat').value)
        return reference

    def _build(self, model_file: str | None, compile_c: bool,
               reference_file: str | None = None) -> None:
        try:
            model = build_model(self.mode, model_file, stance=self.stance)
            if self.stance and not reference_file:
                self.get_logger().warning(
                    "stance without reference_file: the prediction has no foot's load or hip "
                    'motion to preview (the live stream carries the thigh only)')
            reference = self._recorded_reference(reference_file) if reference_file else None
            controller = Controller(model, self.params, reference=reference,
                                    t0=self._now(), enforce_timeout=not self.lockstep,
                                    compile=compile_c)
            controller.supervisor.on_event = self._on_supervisor_event
            controller.warm_up()
            # a real-time loop in Python: everything built so far (the recording's preview, the
            # compiled functions) is moved out of the garbage collector's sight, so that a full
            # collection does not scan it in the middle of a control step (issue 12)
            gc.collect()
            gc.freeze()
        except (ValueError, OSError, RuntimeError) as exc:
            self.get_logger().error(f'controller not built: {str(exc).splitlines()[0]}; '
                                    'publishing nothing')
            return
        with self._lock:
            self.controller = controller
        self.get_logger().info('MPC ready')

    def _now(self) -> float:
        return self._time_of(self.get_clock().now().nanoseconds)

    def _time_of(self, ns: int) -> float:
        """Node seconds of a clock value or stamp in integer nanoseconds."""
        return stamp_time_s(ns - self._origin_ns)

    def _on_supervisor_event(self, event: SupervisorEvent) -> None:
        if self.controller is not None:
            self.controller.events.append(event)
        text = f'supervisor: {event.state.value} at t={event.t:.3f} s ({event.reason})'
        if event.state is SupervisorState.NORMAL:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)

    def _reject(self, why: str) -> None:
        self.rejected += 1
        self.get_logger().warning(f'dropped message: {why}', throttle_duration_sec=2.0)

    def _stamp_of(self, msg: JointState, topic: str) -> float | None:
        """Message time (header stamp, or receipt time if unset); None if reordered."""
        st = msg.header.stamp
        ns = st.sec * 1_000_000_000 + st.nanosec
        t = self._time_of(ns) if ns != 0 else self._now()
        if t <= self._stamp[topic]:
            self._reject(f'{topic}: stamp {t:.3f} s not after {self._stamp[topic]:.3f} s')
            return None
        self._stamp[topic] = t
        return t

    # -- callbacks ------------------------------------------------------------------------------
    def on_mocap(self, msg: JointState) -> None:
        try:
            rows = _rows(msg)
            key = f'{self.side}_knee_flexion'
            if key not in rows:
                return self._reject(f"{MOCAP_TOPIC}: joint '{key}' missing")
            stamp = self._stamp_of(msg, MOCAP_TOPIC)
            if stamp is None:
                return None
            q = rows[key][0]
            th, thd = rows.get(f'{self.side}_thigh_inclination', (0.0, 0.0))
            thd = 0.0 if not math.isfinite(thd) else thd
            with self._lock:
                if self.controller is None:
                    return None
                qd = rows[key][1]
                if not self.controller.offer_reference(stamp, q, th, thd, now_s=self._now(),
                                                       flexion_rate_rad_s=qd):
                    return self._reject(f"{MOCAP_TOPIC}: '{key}' not finite")
        except (ValueError, TypeError, IndexError) as exc:
            self._reject(f'{MOCAP_TOPIC}: {exc}')
        return None

    def on_knee(self, msg: JointState) -> None:
        self._on_state(msg, KNEE_TOPIC)

    def on_orthosis(self, msg: JointState) -> None:
        self._on_state(msg, ORTHOSIS_TOPIC)

    def _on_state(self, msg: JointState, topic: str) -> None:
        try:
            rows = _rows(msg)
            if self._stamp_of(msg, topic) is None:
                return
            raw = self._time_of(msg.header.stamp.sec * 1_000_000_000 +
                                msg.header.stamp.nanosec)
            self._state_stamp[topic] = raw
            if topic == KNEE_TOPIC:
                self._knee = rows
            else:
                self._orthosis = rows
            if self._knee is None or (fits_orthosis(self.mode) and self._orthosis is None):
                return
            with self._lock:
                if self.controller is None:
                    return
                now = raw if self.lockstep else self._now()    # lock-step: the plant's time
                if fits_orthosis(self.mode) and (self._state_stamp.get(KNEE_TOPIC) !=
                                                self._state_stamp.get(ORTHOSIS_TOPIC)):
                    # the model node stamps both halves of a tick's state alike: the other
                    # half is still coming (offered now, the state would pair this tick's knee
                    # with the last tick's orthosis, and the other half would be refused)
                    return
                # the plant's time of the state: the controller brings the state from there to
                # its step's time
                if not self.controller.offer_state(now, self._knee, self._orthosis,
                                                   stamp_s=raw):
                    self._reject(f'{topic}: state incomplete or not finite')
                    return
                if not self._started:
                    src, joint = ACTUATOR_JOINT[self.mode]
                    table = (self._knee if src == 'knee' else self._orthosis) or {}
                    u_meas = table.get(joint, (math.nan, math.nan))[0]
                    u0 = u_meas
                    if self.lockstep:
                        # the plant starts at rest (docs/graph.md): its set-point by the
                        # Plant's rule, as knee simulate starts (the measured length differs
                        # in the last tens of um, which the orthosis loop amplifies)
                        u0 = initial_set_point(self.controller.model, self._knee[KNEE_JOINT][0])
                    self.controller.supervisor.reset(u0, now)
                    self.controller.mpc.reset()
                    self._started = True
                    self.get_logger().info(f'first state: actuator at {u_meas:.6f} m, '
                                           f'supervisor starts at {u0:.6f} m')
        except (ValueError, TypeError, IndexError) as exc:
            self._reject(f'{topic}: {exc}')
            return
        if self.lockstep and raw > self._last_step_t:
            self._step(raw)

    def _step(self, t: float) -> None:
        """One controller step at ``t``: command, reference and status, all stamped ``t``."""
        with self._lock:
            if self.controller is None or not self._started:
                return
            step = self.controller.step(t)
            sup = self.controller.supervisor
            state = sup.state.value
            reason = '' if sup.state is SupervisorState.NORMAL else sup.reason
        self._last_step_t = t
        if not math.isfinite(step.u):     # cannot happen (supervisor), kept as a last guard
            return
        # the rule of knee simulate, the controller's: outside the stroke, or faster than the
        # speed limit (Controller.out_of_limits)
        out = step.out_of_limits
        self.cmd_pub.publish(Float64(data=float(step.u)))
        stamp = Time(nanoseconds=self._origin_ns + int(round(t * 1e9))).to_msg()
        if math.isfinite(step.reference_rad):      # no reference yet: none is published
            ref = JointState()
            ref.header.stamp = stamp
            ref.name = ['knee_flexion']
            ref.position = [step.reference_rad]
            self.ref_pub.publish(ref)
        r = step.result
        values = (f'{step.u:.12g}', f'{r.solve_time_s * 1e3:.6g}', str(int(r.ok)), r.status,
                  state, str(int(out)), '+'.join(r.binding), reason,
                  f'{r.prepare_time_s * 1e3:.6g}', str(int(r.prepared_ahead)))
        diag = DiagnosticArray()
        diag.header.stamp = stamp
        diag.status = [DiagnosticStatus(
            level=DiagnosticStatus.OK if r.ok else DiagnosticStatus.WARN, name='controller_node',
            message=r.status, values=[KeyValue(key=k, value=v) for k, v in zip(STATUS_KEYS, values)])]
        self.status_pub.publish(diag)
        # the next step's preparation (the rollout, linearisation and condensing), between the
        # steps: the next state then only waits for the QP (Mpc.prepare)
        with self._lock:
            if self.controller is not None:
                self.controller.prepare(next_step_time(t, self.controller.params.dt_s))

    def on_reset_faults(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """``~/reset_faults``: release a latched fault (``latch_faults``); the controller then
        commands again after ``recovery_steps`` good steps."""
        with self._lock:
            sup = None if self.controller is None else self.controller.supervisor
            cleared = sup is not None and sup.clear_latch(self._now())
            if cleared and self.controller is not None:
                self.controller.mpc.reset()
        response.success = bool(cleared)
        response.message = ('latched fault cleared; commanding again after '
                            f'{self.params.recovery_steps} good steps' if cleared
                            else 'no latched fault')
        self.get_logger().info(f'{RESET_SERVICE}: {response.message}')
        return response

    def on_timer(self) -> None:
        self._step(self._now())


def create_node(**node_kwargs: Any) -> Node:
    """The controller node (``node_kwargs``: rclpy ``Node`` options: ``cli_args``, ``context``,
    ...), as its ``main`` and a composed process (:mod:`knee_bringup.compose`) make it."""
    return ControllerNode(**node_kwargs)


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT (exit code 0); a bad parameter: one line, exit code 2."""
    rclpy.init(args=args)
    node = None
    bad = ''
    try:
        node = create_node()
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():                         # a real failure, not the shutdown race (a callback
            raise                              # publishing as SIGINT invalidated the context)
    except (InvalidParameterValueException, ValueError) as exc:
        bad = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if bad:
        print(f'controller_node: error: {bad}', file=sys.stderr)    # as every node says it
        raise SystemExit(2)


if __name__ == '__main__':
    main()

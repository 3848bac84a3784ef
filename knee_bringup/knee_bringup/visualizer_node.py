"""visualizer_node: the knee linkage (+ orthosis) as an RViz MarkerArray on ``/knee/markers``.

Thin shell over :mod:`knee_bringup.markers`: subscribes to ``/knee/joint_states`` (the model's
knee flexion, ligament tensions) and ``/orthosis/joint_states`` (hinge angle, strap displacement),
poses the one model definition of ``knee_model`` at the latest state and publishes the scene at
``publish_rate_hz`` whenever a new state arrived.  The orthosis is drawn while its states keep
coming (``orthosis_timeout_s``).  A malformed message is logged (throttled) and skipped.

Parameters (``visualizer_node: ros__parameters:``): ``frame_id`` (default ``femur``, the frame of
the contract), ``publish_rate_hz``, ``orthosis_timeout_s``, ``knee_params_file`` and
``orthosis_params_file`` (empty: knee_model's defaults).  Runs until SIGINT, then exits 0.
"""
from __future__ import annotations

import sys
import time
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from knee_model.spin import spin
from knee_bringup.markers import (KNEE_STATE_TOPIC, MARKER_TOPIC, ORTHOSIS_STATE_TOPIC,
                                  ModelSceneBuilder, joint_positions, scene_markers)

NODE_NAME = 'visualizer_node'


def declare_parameters(node: Any) -> None:
    """Declare the visualizer's parameters on ``node`` (knee launch checks a ``--params``
    file's names against these, :mod:`knee_bringup.preflight`)."""
    ro = {'read_only': True}
    node.declare_parameter('frame_id', 'femur', ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING, description='frame of the markers (femur frame)',
        **ro))
    node.declare_parameter('publish_rate_hz', 30.0, ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, description='marker publishing rate, Hz',
        floating_point_range=[FloatingPointRange(from_value=1.0, to_value=250.0)], **ro))
    node.declare_parameter('orthosis_timeout_s', 1.0, ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE,
        description='draw the orthosis while its states are younger than this (wall), s',
        floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0)], **ro))
    node.declare_parameter('knee_params_file', '', ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING,
        description="knee_model parameter YAML (model_node: ros__parameters:); '' = default",
        **ro))
    node.declare_parameter('orthosis_params_file', '', ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING,
        description="orthosis parameter YAML; '' = knee_model's default", **ro))


class VisualizerNode(Node):
    """Latest knee / orthosis joint states -> :class:`Scene` -> MarkerArray."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        declare_parameters(self)
        self.frame_id = str(self.get_parameter('frame_id').value) or 'femur'
        self.orthosis_timeout_s = float(self.get_parameter('orthosis_timeout_s').value)
        self.builder = ModelSceneBuilder.from_files(
            str(self.get_parameter('knee_params_file').value) or None,
            str(self.get_parameter('orthosis_params_file').value) or None)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.publisher = self.create_publisher(MarkerArray, MARKER_TOPIC, qos)
        self._knee: dict[str, float] | None = None
        self._knee_efforts: dict[str, float] = {}
        self._orthosis: dict[str, float] | None = None
        self._orthosis_wall = -float('inf')
        self._dirty = False
        self.published = 0
        self.create_subscription(JointState, KNEE_STATE_TOPIC, self._on_knee, qos)
        self.create_subscription(JointState, ORTHOSIS_STATE_TOPIC, self._on_orthosis, qos)
        self.create_timer(1.0 / float(self.get_parameter('publish_rate_hz').value), self._publish)
        self.get_logger().info(f'publishing {MARKER_TOPIC} in frame {self.frame_id!r}')

    def _on_knee(self, msg: JointState) -> None:
        try:
            self._knee = joint_positions(msg.name, msg.position, KNEE_STATE_TOPIC,
                                         required=('knee_flexion',))
            self._knee_efforts = joint_positions(msg.name, msg.effort, KNEE_STATE_TOPIC,
                                                 kind='effort') if msg.effort else {}
            self._dirty = True
        except ValueError as exc:
            self.get_logger().warning(f'skipped a message: {exc}', throttle_duration_sec=5.0)

    def _on_orthosis(self, msg: JointState) -> None:
        try:
            self._orthosis = joint_positions(msg.name, msg.position, ORTHOSIS_STATE_TOPIC,
                                             required=('orthosis_hinge',))
            self._orthosis_wall = time.monotonic()
            self._dirty = True
        except ValueError as exc:
            self.get_logger().warning(f'skipped a message: {exc}', throttle_duration_sec=5.0)

    def _publish(self) -> None:
        if not self._dirty or self._knee is None:
            return
        self._dirty = False
        orthosis = (self._orthosis
                    if time.monotonic() - self._orthosis_wall <= self.orthosis_timeout_s else None)
        try:
            scene = self.builder.scene_from_states(self._knee, self._knee_efforts, orthosis)
        except ValueError as exc:  # e.g. a state outside the linkage's range: keep running
            self.get_logger().warning(f'no markers for this state: {exc}',
                                      throttle_duration_sec=5.0)
            return
        stamp = self.get_clock().now().to_msg()
        self.publisher.publish(scene_markers(scene, self.frame_id, stamp))
        self.published += 1


def main(args: list[str] | None = None) -> int:
    """Run the visualizer until SIGINT; exit 0."""
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = VisualizerNode()
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():                         # a real failure, not the shutdown race (a callback
            raise                              # publishing as SIGINT invalidated the context)
    except (ValueError, OSError) as exc:
        print(f'{NODE_NAME}: error: {str(exc).splitlines()[0]}', file=sys.stderr)
        status = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())

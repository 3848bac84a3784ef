"""The launcher's eye on the ROS graph (rclpy): readiness of the nodes, strangers, the end of a run.

A :class:`GraphMonitor` is one small node (``knee_launch_monitor``) in the launcher's process, on
the run's domain, spun by a background thread.  :meth:`GraphMonitor.ready` asks the ROS graph
whether each node of the description has created every publisher and subscription it lists (by
node name); :meth:`GraphMonitor.foreign_publishers` names every publisher on the run's topics
that is not one of the run's own nodes (node names, and the endpoint GID each of them was first
seen with: a stranger that takes a run node's name is caught by its other GID);
:meth:`GraphMonitor.idle_for` tells for how long every monitored topic has been silent after the
measured stream began.  It uses wall time (never ``/clock``).  :func:`domain_is_silent` is the
probe :func:`knee_bringup.isolation.lease_free_domain` uses.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from knee_bringup.graph import CONTRACT_TOPICS, NodeSpec
from knee_model.spin import make_executor, spin


def _message_class(msgtype: str) -> type:
    pkg, kind, name = msgtype.split('/')
    module = __import__(f'{pkg}.{kind}', fromlist=[name])
    return getattr(module, name)


#: the node name rmw reports for an endpoint whose node is not yet known.
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'
#: how long an endpoint may stay without a node name before it counts as a stranger, s (a run
#: node busy loading a long recording announces its name seconds after its endpoints).
UNNAMED_GRACE_S = 5.0
#: longest the monitor's spin waits for an event (s): how soon :meth:`GraphMonitor.close` ends it
MONITOR_SLICE_S = 0.05


class GraphMonitor:
    """See the module docstring; ``measurement_topic`` is the stream that times the run."""

    def __init__(self, measurement_topic: str,
                 topics: Mapping[str, str] | None = None, domain_id: int | None = None) -> None:
        self.context = Context()
        rclpy.init(args=['--ros-args'], context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node('knee_launch_monitor', context=self.context)
        #: (topic, node name) -> the publisher GID the run's own node was first seen with
        self._own_gids: dict[tuple[str, str], bytes] = {}
        #: publisher GID -> when it was first seen without a node name (discovery in progress)
        self._unnamed_since: dict[bytes, float] = {}
        self.messages = 0
        self.last_wall: float | None = None
        self.last_any_wall: float | None = None
        # serialized (raw, nothing deserialized) and RELIABLE with a deep queue: a best-effort
        # reader never acknowledges, and a publisher that paces itself on acknowledgements
        # (mocap_node's fast mode, wait_for_all_acked) would then wait out its timeout every frame
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._subs = []
        for topic, msgtype in (topics or CONTRACT_TOPICS).items():
            callback = self._on_measurement if topic == measurement_topic else self._on_other
            self._subs.append(self.node.create_subscription(
                _message_class(msgtype), topic, callback, qos, raw=True))
        self.executor = make_executor(self.node)
        self._closing = False
        self._thread = threading.Thread(target=self._spin, daemon=True, name='graph-monitor')
        self._thread.start()

    def _spin(self) -> None:
        try:
            spin(self.node, until=lambda: self._closing, executor=self.executor,
                 slice_s=MONITOR_SLICE_S)
        except ExternalShutdownException:
            pass

    def _on_measurement(self, data: bytes) -> None:
        self.messages += 1
        self.last_wall = self.last_any_wall = time.monotonic()

    def _on_other(self, data: bytes) -> None:
        self.last_any_wall = time.monotonic()

    def missing(self, specs: Sequence[NodeSpec]) -> list[str]:
        """What the graph does not show yet: ``'model_node publishes /knee/joint_states'``..."""
        out = []
        for spec in specs:
            for topic in spec.publishes:
                names = {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}
                if spec.name not in names:
                    out.append(f'{spec.name} publishes {topic}')
            for topic in spec.subscribes:
                names = {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}
                if spec.name not in names:
                    out.append(f'{spec.name} subscribes {topic}')
        return out

    def foreign_publishers(self, own_nodes: Sequence[str],
                           topics: Sequence[str]) -> list[str]:
        """Publishers on ``topics`` that are not the run's: ``'/orthosis/screw_length_cmd: node
        /stranger'``.  A publisher whose node name is one of ``own_nodes`` is trusted with the GID
        it is first seen with; another GID under that name on that topic is a stranger too."""
        out = []
        own = set(own_nodes)
        now = time.monotonic()
        for topic in topics:
            for info in self.node.get_publishers_info_by_topic(topic):
                name = info.node_name
                fqn = info.node_namespace.rstrip('/') + '/' + name
                gid = bytes(info.endpoint_gid)
                if name == UNKNOWN_NODE_NAME:
                    # the endpoint is discovered before its node's name (ros_discovery_info):
                    # a stranger only if it stays nameless
                    since = self._unnamed_since.setdefault(gid, now)
                    if now - since > UNNAMED_GRACE_S:
                        out.append(f'{topic}: a publisher whose node never announced its name')
                    continue
                if name in own:
                    first = self._own_gids.setdefault((topic, name), gid)
                    if first == gid:
                        continue
                    out.append(f'{topic}: a second node {fqn} (not the run\'s own)')
                else:
                    out.append(f'{topic}: node {fqn}')
        return out

    def ready(self, specs: Sequence[NodeSpec]) -> bool:
        """Every publisher and subscription of ``specs`` is on the graph."""
        return not self.missing(specs)

    def idle_for(self) -> float:
        """Seconds since the last message on any topic, 0 before the first measured one.

        So a run is over only once the nodes downstream of the replay have worked off what was
        queued for them (their outputs have stopped too), not when the replay alone went quiet.
        """
        if self.last_wall is None or self.last_any_wall is None:
            return 0.0
        return time.monotonic() - self.last_any_wall

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self._closing = True
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def domain_is_silent(domain_id: int, wait_s: float = 0.6) -> bool:
    """True if no ROS participant other than this probe is seen on ``domain_id`` within
    ``wait_s`` (discovery within the environment's ``ROS_AUTOMATIC_DISCOVERY_RANGE``)."""
    context = Context()
    rclpy.init(args=['--ros-args'], context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = Node('knee_domain_probe', context=context)
        executor = make_executor(node)
        end = time.monotonic() + wait_s
        others: list[tuple[str, str]] = []
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            others = [n for n in node.get_node_names_and_namespaces()
                      if n[0] != 'knee_domain_probe']
            if others:
                break
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
        return not others
    finally:
        rclpy.try_shutdown(context=context)

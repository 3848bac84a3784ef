"""The executor every node of the graph runs on, and the loop that spins it.

rclpy's default :class:`~rclpy.executors.SingleThreadedExecutor` rebuilds its wait set in Python
on every wake-up: on this project's 2-core machine a node taking 1,000 small messages a second
spends 40 % of a core on that alone, and the real-time graph (mocap, model, controller, recorder
at 100 Hz) then needs more than the two cores, so the controller's steps wait for a core and
miss their deadline (issue 12).  The :func:`rclpy.experimental.EventsExecutor` (C++, shipped
with rclpy since Jazzy) dispatches each event as it comes: the same node takes 15 % of a core
(``bench/bench_executor.py``).

It is the default.  ``KNEE_EXECUTOR=single`` (environment, read when a node starts) selects
rclpy's SingleThreadedExecutor, the reference behaviour, in case an rclpy release breaks the
experimental one.

:func:`spin` spins in slices of :data:`SPIN_SLICE_S` rather than with ``rclpy.spin``: the
EventsExecutor's ``spin()`` does not return once a signal has shut the context down (it busy
waits), while a slice returns and the loop sees the context is no longer ok.  The exceptions a
node's ``main`` handles are unchanged: ``KeyboardInterrupt`` on SIGINT, ``ExternalShutdownException``
on SIGTERM, a callback's own exception propagates.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:                       # rclpy is imported by the node process, not at import
    from rclpy.executors import Executor
    from rclpy.node import Node

#: the environment variable that picks the executor, and its values
EXECUTOR_ENV = 'KNEE_EXECUTOR'
EXECUTORS = ('events', 'single')
#: longest a spin slice waits for an event (s): how soon a stop is seen
SPIN_SLICE_S = 0.1


def executor_kind() -> str:
    """The executor the environment asks for (:data:`EXECUTOR_ENV`; default ``events``)."""
    kind = os.environ.get(EXECUTOR_ENV, '').strip().lower() or 'events'
    if kind not in EXECUTORS:
        raise ValueError(f'{EXECUTOR_ENV}={kind!r}: not one of {", ".join(EXECUTORS)}')
    return kind


def make_executor(node: Node) -> Executor:
    """A new executor of :func:`executor_kind` on the node's context, the node added."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    ex: Executor
    if executor_kind() == 'events':
        ex = EventsExecutor(context=node.context)
    else:
        ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    return ex


def spin(node: Node, until: Callable[[], bool] | None = None,
         executor: Executor | None = None, slice_s: float = SPIN_SLICE_S) -> Executor:
    """Run the node's callbacks until its context shuts down (a stop signal) or ``until()`` is
    true; the executor (made by :func:`make_executor` unless given), to spin on afterwards."""
    ex = make_executor(node) if executor is None else executor
    while node.context.ok() and not (until is not None and until()):
        ex.spin_once(timeout_sec=slice_s)
    return ex

"""Several nodes of the graph in one process, on one executor (``knee launch --compose``).

ROS 2 users compose performance-critical nodes into one process so that their messages do not
cross a process boundary: here the control chain, mocap -> model -> controller (the recorder
and the visualizer keep their own processes).  rclpy has no component container, so this module
is one: it makes each member node with its own command-line arguments (``Node(cli_args=...)``:
its name, parameter files, overrides and remappings, exactly those of its own process in
:func:`knee_bringup.graph.node_command`), adds them all to one executor
(:func:`knee_model.spin.make_executor`: rclpy's EventsExecutor) and spins it in one thread.
The members' callbacks then run one after the other, and a message between them is delivered
inside the process (Fast DDS's intra-process path) instead of waking another process.

The launcher starts the mocap replay last, once the other nodes are up (its readiness check and
settle time).  A *deferred* member is made only when the process receives :data:`START_SIGNAL`,
which the launcher sends where it would otherwise start the mocap node's process.

Command line (after the interpreter's, see :func:`command`)::

    --member KEY MODULE [--deferred] --ros-args ...  [--member ...]

``MODULE`` is the node's module; it has ``create_node(**node_kwargs)`` (the node's ``main``
makes its node the same way).  Errors: a node that cannot be made (a bad parameter or file)
prints one line naming it and the process exits 2, as the node's own process does (an error a
callback raises while the members spin: one line ``composed: ...``, exit 2); SIGINT or SIGTERM
stop every member and exit 0.  Real-time priority (``realtime_priority``, the highest any member
asks for) is applied once every member exists.
"""
from __future__ import annotations

import importlib
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

#: the signal that makes the deferred members (the launcher: "the others are up, replay now")
START_SIGNAL = signal.SIGUSR1
#: the module every composed process runs (through :mod:`knee_bringup.node_process`)
MODULE = 'knee_bringup.compose'
#: the argument that begins a member, and the flag that defers it
MEMBER_ARG, DEFERRED_ARG = '--member', '--deferred'
#: exit status of a member that cannot be made (that of a node's own process)
BAD_NODE_EXIT = 2


@dataclass(frozen=True)
class Member:
    """One node of the composed process."""

    #: the launcher's key (``mocap``, ``model``, ``controller``)
    key: str
    #: the node's module (it has ``create_node``)
    module: str
    #: its own ROS arguments, ``--ros-args`` first
    ros_args: tuple[str, ...]
    #: made once :data:`START_SIGNAL` comes, not at start-up
    deferred: bool = False

    @property
    def node_name(self) -> str:
        """The node's name, from its ``-r __node:=NAME`` argument (else the key)."""
        for arg in self.ros_args:
            if arg.startswith('__node:='):
                return arg.split(':=', 1)[1]
        return self.key

    def argv(self) -> list[str]:
        """This member's part of the process's command line."""
        return ([MEMBER_ARG, self.key, self.module] + ([DEFERRED_ARG] if self.deferred else [])
                + list(self.ros_args))


def parse_members(argv: Sequence[str]) -> list[Member]:
    """The members of a command line made of :meth:`Member.argv` parts (ValueError: one line
    naming what is wrong)."""
    args = list(argv)
    if not args:
        raise ValueError(f'compose: no members (expected {MEMBER_ARG} KEY MODULE --ros-args ...)')
    members: list[Member] = []
    starts = [i for i, a in enumerate(args) if a == MEMBER_ARG]
    if not starts or starts[0] != 0:
        raise ValueError(f'compose: arguments must begin with {MEMBER_ARG}, got {args[0]!r}')
    for begin, end in zip(starts, starts[1:] + [len(args)]):
        part = args[begin + 1:end]
        if len(part) < 2:
            raise ValueError(f'compose: {MEMBER_ARG} needs KEY and MODULE, got {part!r}')
        key, module, rest = part[0], part[1], part[2:]
        deferred = bool(rest) and rest[0] == DEFERRED_ARG
        if deferred:
            rest = rest[1:]
        if not rest or rest[0] != '--ros-args':
            raise ValueError(f'compose: member {key}: its arguments must begin with --ros-args')
        if any(m.key == key for m in members):
            raise ValueError(f'compose: member {key} given twice')
        members.append(Member(key, module, tuple(rest), deferred))
    return members


def command(members: Sequence[Member], python: str | None = None) -> list[str]:
    """The argv of a composed process of ``members`` (run through
    :mod:`knee_bringup.node_process`, as every node process of ``knee launch``)."""
    from knee_bringup.graph import runner_argv
    argv = runner_argv(MODULE, 'main', python)
    for member in members:
        argv += member.argv()
    return argv


class _Start:
    """:data:`START_SIGNAL` received: the deferred members may be made."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def __call__(self, signum: int, frame: object) -> None:
        self.event.set()


def _make(member: Member) -> Any:
    """The member's node (its module's ``create_node`` with its own arguments)."""
    module = importlib.import_module(member.module)
    factory = getattr(module, 'create_node', None)
    if factory is None:
        raise ValueError(f'compose: member {member.key}: {member.module} has no create_node')
    return factory(cli_args=list(member.ros_args))


def main(argv: Sequence[str] | None = None) -> int:
    """Make the members, spin them on one executor until SIGINT / SIGTERM; the exit status."""
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.exceptions import InvalidParameterValueException, ParameterException
    from rclpy.executors import ExternalShutdownException
    from knee_model.spin import PRIORITY_PARAM, make_executor, spin

    try:
        members = parse_members(sys.argv[1:] if argv is None else argv)
    except ValueError as exc:
        print(str(exc), file=sys.stderr)
        return BAD_NODE_EXIT
    start = _Start()
    signal.signal(START_SIGNAL, start)
    # no global ROS arguments: each member has its own (the process's argv holds all of them)
    rclpy.init(args=['knee_compose'])
    nodes: list[Any] = []
    making: Member | None = None               # the member being made; None once they all are
    deferred = [m for m in members if m.deferred]
    try:
        executor = None
        for group in ([m for m in members if not m.deferred], deferred):
            for member in group:
                making = member
                nodes.append(_make(member))
                if executor is None:
                    executor = make_executor(nodes[0])
                else:
                    executor.add_node(nodes[-1])
            making = None
            last = group is deferred or not deferred
            if not nodes:                      # every member deferred
                while not start.event.wait(0.1):
                    pass
                continue
            # real-time priority once every member exists, the highest any member asks for (the
            # deferred replay's build, which loads its recording, runs at normal priority)
            lead = max(nodes, key=lambda n: int(n.get_parameter(PRIORITY_PARAM).value)
                       if n.has_parameter(PRIORITY_PARAM) else 0)
            spin(lead, until=None if last else start.event.is_set, executor=executor,
                 apply_priority=last)
            if last or not lead.context.ok():  # stopped, before the deferred members or after
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():                         # a real failure, not the shutdown race
            raise
    except (ValueError, OSError, ParameterException, InvalidParameterValueException) as exc:
        # a member that cannot be made is named; an error out of a callback while they spin is
        # the composed process's (one executor runs every member's callbacks)
        who = making.node_name if making is not None else 'composed'
        print(f'{who}: error: {" ".join(str(exc).split())}', file=sys.stderr)
        _destroy(nodes)
        rclpy.try_shutdown()
        return BAD_NODE_EXIT
    _destroy(nodes)
    rclpy.try_shutdown()
    return 0


def _destroy(nodes: Sequence[Any]) -> None:
    """Destroy the members' nodes, the last made first."""
    for node in reversed(nodes):
        node.destroy_node()

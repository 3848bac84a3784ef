"""How ``knee launch`` runs a node's entry point in its process: a stop is never a traceback.

The launcher stops a node with SIGINT (then SIGTERM, see :mod:`knee_bringup.process_group`) at
any moment, also while the node is still importing rclpy and casadi or building itself, before
its ``main`` has reached the ``try`` that turns the signal into a clean exit.  :func:`run` is the
first thing the node process executes (:func:`knee_bringup.graph.node_command`,
:func:`knee_bringup.graph.runs_node_process`).  Importing this module installs the handlers:
only a node process imports it.

* SIGINT and SIGTERM raise ``KeyboardInterrupt`` once (as Python does for SIGINT).  Where
  Python cannot raise it (the signal lands in a weak-reference callback or a ``__del__``, such
  as the import system's module-lock callbacks: Python prints "Exception ignored" and goes on),
  :func:`_unraisable` keeps that quiet and delivers the stop again from outside the callback,
  and :func:`run` does not start a node whose stop came while it was imported; rclpy, when
  its ``init`` installs its own handlers, calls this one after shutting its context down; a
  signal that comes before the node's import began ends the process at once;
* once a stop signal has come, whatever the interrupted start-up raises (``KeyboardInterrupt``,
  a ``KeyError`` or ``RCLError`` of a half-built node, a thread that loses its context) ends the
  process quietly with status 0, as a node stopped while running does; before that, errors are
  the node's own (its one-line messages and exit statuses are kept).

Only the standard library is imported here, so that the handlers are in place at once.  The
launcher starts the node with both signals blocked (``ProcessGroup.start(hold_stop_signals=True)``,
inherited through ``exec``): one sent while the interpreter itself starts (``site``, the
editable installs' path hooks) stays pending until this module has installed its handler and
unblocks them, so it is never a traceback of the interpreter's start-up either.
"""
from __future__ import annotations

import signal
from types import FrameType

#: the signals that stop a node.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Stop:
    """The stop signals received so far; once :attr:`armed` (the node runs), the first one
    interrupts the main thread (before that, :func:`run` sees it and does not start the node)."""

    def __init__(self) -> None:
        self.signals: list[int] = []
        self.armed = False
        self.raised = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.signals.append(signum)
        if self.armed and not self.raised:
            self.raised = True
            raise KeyboardInterrupt


#: installed as this module is imported, before anything else (the next imports included)
_STOP = _Stop()
for _sig in STOP_SIGNALS:
    signal.signal(_sig, _STOP)

#: how long after a swallowed stop it is delivered again (s): the callback that swallowed it
#: has returned by then
REDELIVER_DELAY_S = 0.01


def _unraisable(unraisable: 'sys.UnraisableHookArgs') -> None:
    """``sys.unraisablehook``: a stop's ``KeyboardInterrupt`` that Python could not raise
    (it came inside a callback whose exceptions are ignored) is not printed; the stop is sent
    again a moment later, from a thread, so that it interrupts the main thread outside that
    callback.  Once a stop has come, the rest is not printed either (the finalizers of objects
    the stop left half-built); before it, Python's own report."""
    stop = _STOP
    if not stop.signals:
        sys.__unraisablehook__(unraisable)
    elif isinstance(unraisable.exc_value, KeyboardInterrupt):
        stop.raised = False
        timer = threading.Timer(REDELIVER_DELAY_S, os.kill, (os.getpid(), stop.signals[-1]))
        timer.daemon = True
        timer.start()
    # else: the ``__del__`` of an object the stop left half-built (an rclpy Executor stopped
    # inside its ``__init__`` lacks attributes its ``__del__`` reads): part of the stop, as quiet
    # as the rest of it
# the launcher starts nodes with these blocked (process_group hold_stop_signals): one that came
# during the interpreter's start-up is delivered now, to the handler
signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)

import importlib  # noqa: E402  (after the handlers: a stop during these imports is quiet too)
import os  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
from typing import Any  # noqa: E402

sys.unraisablehook = _unraisable


def run(module: str, function: str) -> int:
    """Import ``module`` and call ``function()`` (a node's ``main``); its exit status, 0 when it
    was stopped by SIGINT or SIGTERM at any point."""
    stop = _STOP
    default_hook = threading.excepthook

    def thread_hook(args: Any) -> None:
        if not stop.signals:
            default_hook(args)

    threading.excepthook = thread_hook
    try:
        stop.armed = True
        if stop.signals:                       # stopped before it began
            return 0
        main = getattr(importlib.import_module(module), function)
        if stop.signals:                       # stopped while it was imported
            return 0
        code = main()
    except SystemExit as exc:
        if stop.signals:
            return 0
        code = exc.code
    except BaseException:
        if not stop.signals:
            raise
        return 0
    finally:
        stop.armed = False                     # a stop from here on: the process is ending
    if isinstance(code, str):
        print(code, file=sys.stderr)
        return 1
    return int(code or 0)


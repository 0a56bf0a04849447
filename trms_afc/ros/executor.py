"""
rclpy glue shared by the nodes: the executor, the main loop and the order of shutdown.

``make_executor`` returns the ``SingleThreadedExecutor``; ``TRMS_EXECUTOR=events`` opts in
to ``rclpy.experimental.EventsExecutor`` for measurements only (it has open segfaults, rclpy
#1641 and #1644). ``spin`` spins in finite slices: in rclpy 7.1.6 the EventsExecutor's
``spin()`` and any wait with an infinite timeout block forever without running callbacks.

``spin_node`` is the whole ``main()`` of every node. Its main thread does nothing but wait
for SIGINT / SIGTERM / SIGHUP (``StopSignals``) while the executor spins in a thread of its
own (``SpinThread``). On a signal the node's ``halt()`` runs first (the driver: 0 V on the
rig), within a millisecond, before the executor, the node or rclpy are torn down
(``stop_node``). rclpy's own signal handlers are not installed: they shut the context down
from a signal thread while callbacks still run, and chain to the default action of SIGTERM,
which kills the process (exit -15) when it comes at the wrong moment (issue 17).

The shutdown has a deadline, ``TEARDOWN_TIMEOUT``, kept by faulthandler's own C thread, so
it holds even while a call into rclpy keeps the GIL: past it every thread's Python stack goes
to the log and the process ends with status 1. (Once in CI the controller hung in
``destroy_node``, in the middleware's teardown of its participant, until the launcher's
SIGKILL: its stop signals cannot run while the main thread is inside that call.)
"""

import faulthandler
import os
import select
import signal
import sys
import threading
import time
from typing import Callable
from typing import Optional
from typing import Tuple

import rclpy
import rclpy.logging
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from trms_afc.ros.node_parameters import ParameterError
from trms_afc.safety.rig_loop import SWITCH_INTERVAL

SPIN_SLICE = 0.25  # [s] longest wait of one spin call; see the module docstring
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
WATCH_PERIOD = 0.2  # [s] how often the main thread of a rig node checks its threads
JOIN_TIMEOUT = 2.0  # [s] longest wait for the spin thread at shutdown
# [s] longest shutdown, from the stop to rclpy's: halt, the spin thread's join, executor and
# node destroyed, rclpy shut down; under the launcher's 5 s before it escalates to SIGTERM.
TEARDOWN_TIMEOUT = 4.0


def make_executor(context=None):
    """
    Return a SingleThreadedExecutor on ``context``; an EventsExecutor with TRMS_EXECUTOR=events.

    The EventsExecutor of rclpy 7.1.6 has open segfaults (rclpy #1641, #1644), so it is only
    an opt-in for measurements; without it (no such class, or it cannot start: it enables
    ``faulthandler``, which needs a real stderr file) the SingleThreadedExecutor is used.
    """
    if os.environ.get('TRMS_EXECUTOR', 'single') == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except (ImportError, AttributeError, RuntimeError, OSError, ValueError):
            pass
    return SingleThreadedExecutor(context=context)


def spin(executor, until: Optional[Callable[[], bool]] = None,
         slice_sec: float = SPIN_SLICE) -> None:
    """
    Run callbacks until the context shuts down or ``until()`` becomes true.

    Raises ExternalShutdownException (or KeyboardInterrupt) like ``Executor.spin``.
    """
    never = Future()
    while executor.context.ok():
        if until is not None and until():
            return
        executor.spin_until_future_complete(never, timeout_sec=slice_sec)
    raise ExternalShutdownException()


def shut_down_under_us(context=None) -> bool:
    """
    Tell whether an error from a callback only means that the context is being shut down.

    Ctrl-C or SIGTERM shut the context down from the signal handler, possibly while a
    callback runs: its next ``publish`` then raises instead of the spin raising
    ExternalShutdownException. Such an error is part of a normal shutdown.
    """
    return not (context or rclpy.get_default_context()).ok()


class StopSignals:
    """
    Turn SIGINT / SIGTERM / SIGHUP into a byte on a pipe that the main thread waits on.

    CPython's C-level handler writes the signal number to the wakeup fd whichever thread the
    kernel delivers the signal to (threads created before us, e.g. BLAS pools, do not block
    it), so ``wait`` returns within the time the main thread needs to get the GIL.
    """

    def __init__(self, signals=STOP_SIGNALS):
        self._read, self._write = os.pipe()
        os.set_blocking(self._read, False)
        os.set_blocking(self._write, False)
        self._signals = tuple(signals)
        self.received: Optional[signal.Signals] = None
        self._previous_fd = signal.set_wakeup_fd(self._write, warn_on_full_buffer=False)
        self._previous = {s: signal.signal(s, self._ignore) for s in self._signals}

    @staticmethod
    def _ignore(signum, frame) -> None:
        """Keep the disposition off SIG_DFL (which would kill the process); wait() acts."""

    def wait(self, timeout: float) -> Optional[signal.Signals]:
        """Return the first stop signal received within ``timeout`` s, or None (latched)."""
        if self.received is not None:
            return self.received
        ready, _, _ = select.select([self._read], [], [], timeout)
        if not ready:
            return None
        try:
            data = os.read(self._read, 64)
        except BlockingIOError:
            return None
        for number in data:
            if number in self._signals:
                self.received = signal.Signals(number)
                return self.received
        return None

    def poll(self) -> bool:
        """Tell, without waiting, whether a stop signal has come."""
        return self.wait(0.0) is not None

    def close(self) -> None:
        """Restore the previous handlers and wakeup fd."""
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        signal.set_wakeup_fd(self._previous_fd)
        os.close(self._read)
        os.close(self._write)


class SpinThread:
    """Spin ``executor`` in a thread until ``stop()``; an error in it ends it (``error``)."""

    def __init__(self, executor):
        self.executor = executor
        self.error: Optional[BaseException] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='executor', daemon=True)

    @property
    def running(self) -> bool:
        """Tell whether the thread is alive."""
        return self._thread.is_alive()

    def start(self) -> 'SpinThread':
        """Start spinning; return self."""
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set() and self.executor.context.ok():
                self.executor.spin_once(timeout_sec=SPIN_SLICE)
        except ExternalShutdownException:
            pass
        except BaseException as err:  # noqa: B902 - reported by the main thread
            self.error = err

    def stop(self, timeout: float = JOIN_TIMEOUT) -> bool:
        """End the spin (the running callback finishes first); True if the thread ended."""
        self._stop.set()
        self.executor.wake()
        if self._thread.ident is not None:
            self._thread.join(timeout)
        return not self._thread.is_alive()


def _trace(node, event: str) -> None:
    """Record a shutdown step on ``node.shutdown_trace`` (monotonic time) if it keeps one."""
    trace = getattr(node, 'shutdown_trace', None)
    if trace is not None:
        trace.append((event, time.monotonic()))


def stop_node(node, spinner: Optional[SpinThread], reason: str) -> None:
    """
    Take a node down in the order that keeps a rig safe.

    1. ``node.halt(reason)`` where the node has one (the driver: 0 V on the rig, backend
       marked stopped, loop told to end);
    2. the spin thread stopped and joined (no callback runs after this);
    3. the executor shut down, the node destroyed (``destroy_node`` closes the backend);
    4. rclpy shut down.
    Each step is recorded in ``node.shutdown_trace``.
    """
    halt = getattr(node, 'halt', None)
    if halt is not None:
        halt(reason)
    if spinner is not None:
        if not spinner.stop():
            node.get_logger().warn('executor thread still busy after '
                                   f'{JOIN_TIMEOUT:g} s; tearing down anyway')
        _trace(node, 'executor_stopped')
        spinner.executor.shutdown(timeout_sec=0.0)
    node.destroy_node()
    _trace(node, 'node_destroyed')


def spin_node(make_node: Callable, args=None, fatal: Tuple[type, ...] = ()) -> int:
    """
    Run a node as its ``main()``: init, build, spin; always stop, destroy and shut down.

    See the module docstring. ``make_node()`` may return a node with ``halt(reason)`` and a
    ``running()`` that turns false when the node can no longer run (its loop died). Returns
    the exit status: 0 after a stop signal or the context's shutdown, 1 when a thread of the
    node died (and, without returning, when the shutdown overran ``TEARDOWN_TIMEOUT``).
    ``ParameterError`` and ``fatal`` exceptions end the process with their message (status 1)
    instead of a traceback.
    """
    # Every node's timers, not only the rig loop's, should not wait 5 ms for the GIL.
    sys.setswitchinterval(SWITCH_INTERVAL)
    # Python stacks of every thread on a crash, and on SIGUSR1 for a node that hangs.
    faulthandler.enable()
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    stop_signals = StopSignals()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = spinner = reason = None
    status = 0
    try:
        try:
            node = make_node()
        except (ParameterError,) + tuple(fatal) as err:
            raise SystemExit(f'error: {err}')
        executor = make_executor()
        executor.add_node(node)
        spinner = SpinThread(executor).start()
        running = getattr(node, 'running', lambda: True)
        while reason is None:
            received = stop_signals.wait(WATCH_PERIOD)
            if received is not None:
                reason = received.name
                _trace(node, f'{reason}_received')
            elif not spinner.running:
                reason = 'context shut down'
                if spinner.error is not None:
                    reason, status = f'executor thread died: {spinner.error!r}', 1
            elif not running():
                reason, status = "the node's loop ended", 1
    finally:
        faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT, exit=True)
        try:
            _shut_down(node, spinner, reason or 'exit')
            stop_signals.close()
        finally:
            faulthandler.cancel_dump_traceback_later()
    return status


def _shut_down(node, spinner: Optional[SpinThread], reason: str) -> None:
    """``stop_node`` (if a node was made), then rclpy's shutdown, whatever happened."""
    if node is None:
        rclpy.try_shutdown()
        return
    try:
        stop_node(node, spinner, reason)
    finally:
        rclpy.try_shutdown()
        _trace(node, 'rclpy_shutdown')
        report_shutdown(node)


def report_shutdown(node) -> None:
    """Log the shutdown steps of ``node`` in order, in ms after the first one."""
    trace = getattr(node, 'shutdown_trace', None)
    if not trace:
        return
    t0 = trace[0][1]
    steps = ', '.join(f'{event} +{(t - t0) * 1e3:.3f} ms' for event, t in trace)
    # Not the node's logger: the context is shut down (no /rosout).
    rclpy.logging.get_logger(node.get_logger().name).info(f'shutdown order: {steps}')

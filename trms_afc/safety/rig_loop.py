"""
The driver's real-time loop: ``tick(now)`` every ``period`` seconds on the steady clock.

Pure (no rclpy). The loop runs in a thread of its own, so no executor, callback flood or
ROS clock can hold it up or switch it off: it is paced by ``time.monotonic`` with absolute
deadlines (``start + k * period``), so a late tick does not shift the ones after it. When the
loop falls more than one period behind (the process was descheduled) it does not fire a burst
of ticks to catch up: it skips to the next deadline from now and counts the skipped ones;
the backend catches up the plant time itself (``rig.sim_backend.Pacer``).

On a 2-core machine a flood from another process also takes CPU time, and a loop thread
at normal priority then waits its turn behind the executor's and the middleware's threads.
With ``priority`` > 0 the loop thread asks for ``SCHED_FIFO`` at that priority, so it runs
as soon as its deadline comes (a tick is short and the loop always sleeps between ticks, so
it cannot starve the machine; the kernel also keeps 5 % for others). Without the right
(``CAP_SYS_NICE``, e.g. not root) the loop runs at normal priority and ``scheduling`` says
so, with the reason.

A loop that dies (a tick raised past its guard) calls ``on_death``: without ticks nothing
checks the watchdog, so its owner must stop the rig. ``stop()`` wakes the loop at once (it
waits on an Event, not in a sleep) and can be called from any thread, a signal path
included; the tick that is running finishes first.

Python hands the GIL between threads only every ``sys.getswitchinterval()`` (5 ms by
default): a busy executor thread in the same process would then hold the loop up by more
than a 500 Hz period. ``start()`` lowers the process' interval to ``SWITCH_INTERVAL`` (never
raises it), whoever embeds the loop: a node's ``main()``, the launcher's in-process nodes, a
test.
"""

import os
import sys
import threading
import time
from typing import Callable
from typing import Optional

SWITCH_INTERVAL = 2e-4  # [s] longest GIL hold another thread may impose on the loop


class RigLoop:
    """Call ``tick(now)`` every ``period`` s in a thread until ``stop()``."""

    def __init__(self, period: float, tick: Callable[[float], None], name: str = 'rig_loop',
                 on_death: Callable[[BaseException], None] = None, priority: int = 0):
        """Tick every ``period`` s; ``on_death(error)`` runs if a tick ends the loop."""
        if not period > 0.0:
            raise ValueError(f'loop period must be > 0 s, got {period}')
        if not 0 <= priority <= 99:
            raise ValueError(f'loop priority must be in [0, 99], got {priority}')
        self.period = float(period)
        self.priority = int(priority)
        self.scheduling = 'not started'   # what the loop thread got (diagnostics)
        self.tick = tick
        self.on_death = on_death
        self.last_tick = time.monotonic()   # when the last tick started [s, monotonic]
        self.skipped = 0                 # deadlines passed over after a stall
        self.error: Optional[BaseException] = None   # what ended the loop, if not stop()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    @property
    def running(self) -> bool:
        """Tell whether the loop thread is alive."""
        return self._thread.is_alive()

    @property
    def stopping(self) -> bool:
        """Tell whether ``stop()`` was called."""
        return self._stop.is_set()

    def start(self) -> 'RigLoop':
        """Start the thread (lowering the GIL switch interval, see above); return self."""
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        # The time since construction (a backend that opened slowly) is no stall of the loop.
        self.last_tick = time.monotonic()
        self._thread.start()
        return self

    def stop(self, timeout: Optional[float] = 1.0) -> bool:
        """Ask the loop to end and wait up to ``timeout`` s (None: no wait); True if it ended."""
        self._stop.set()
        if timeout is None or threading.current_thread() is self._thread:
            return not self._thread.is_alive()
        if self._thread.ident is not None:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _set_scheduling(self) -> None:
        if self.priority == 0:
            self.scheduling = 'normal'
            return
        try:
            # pid 0: the calling thread only, not the process.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            self.scheduling = f'SCHED_FIFO {self.priority}'
        except (OSError, AttributeError) as err:
            self.scheduling = f'normal (SCHED_FIFO {self.priority} refused: {err})'

    def _run(self) -> None:
        self._set_scheduling()
        deadline = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now < deadline:
                    if self._stop.wait(deadline - now):
                        break
                    now = time.monotonic()
                self.last_tick = now
                self.tick(now)
                deadline += self.period
                behind = time.monotonic() - deadline
                if behind > self.period:
                    missed = int(behind / self.period)
                    self.skipped += missed
                    deadline += missed * self.period
        except BaseException as err:  # noqa: B902 - the owner must learn why the loop died
            self.error = err
            if self.on_death is not None:
                self.on_death(err)
            raise

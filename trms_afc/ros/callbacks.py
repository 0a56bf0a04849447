"""
Callbacks that cannot crash a node, and a throttled log for a pure core.

``CallbackGuard.wrap(callback)``: an exception in a callback is handed to the node's
``on_error`` (which makes it safe, e.g. 0 V and FAULT, and says why), logged once a second
with its traceback, and a service gets ``success=false`` with that reason. While the node
shuts down the exception only calls ``on_shutdown``: rclpy raises in callbacks then, and
that is no fault. ``skipped()`` can refuse every callback (a driver that is stopping).
"""

import time
import traceback
from typing import Callable
from typing import Optional

from trms_afc.ros.executor import shut_down_under_us
from trms_afc.safety import rules

THROTTLE = 1.0   # [s] least time between two messages of one kind


def failed_response(args: tuple, message: str):
    """Return a service callback's response (its 2nd argument) marked failed, else None."""
    if len(args) == 2 and hasattr(args[1], 'success'):
        args[1].success, args[1].message = False, message
        return args[1]
    return None


class CallbackGuard:
    """Wraps a node's callbacks (see the module docstring)."""

    def __init__(self, node, on_error: Callable[[str, BaseException], str],
                 on_shutdown: Callable[[], None] = None,
                 skipped: Callable[[], Optional[str]] = None):
        self.node = node
        self.on_error = on_error
        self.on_shutdown = on_shutdown
        self.skipped = skipped

    def wrap(self, callback: Callable) -> Callable:
        """Return ``callback`` guarded."""
        guarded = rules.guard(callback, self._failed)
        if self.skipped is None:
            return guarded

        def checked(*args):
            why = self.skipped()
            return failed_response(args, why) if why else guarded(*args)
        return checked

    def _failed(self, name: str, err: BaseException, args: tuple):
        if shut_down_under_us(self.node.context):
            if self.on_shutdown is not None:
                self.on_shutdown()
            return failed_response(args, 'shutting down')
        reason = self.on_error(name, err)
        self.node.get_logger().error(
            f'exception in {name} ({reason}): '
            + ''.join(traceback.format_exception(err)).rstrip(), throttle_duration_sec=THROTTLE)
        return failed_response(args, reason)


class ThrottledLog:
    """``log(level, text, key=None)`` for a pure core: at most one message a THROTTLE per key."""

    def __init__(self, logger):
        self.logger = logger
        self._last = {}     # key -> monotonic time of its last message [s]

    def __call__(self, level: str, text: str, key=None) -> None:
        """Log ``text`` at ``level`` ('error', 'warn' or 'info')."""
        now = time.monotonic()
        if key is not None:
            if now - self._last.get(key, -THROTTLE) < THROTTLE:
                return
            self._last[key] = now
        # One call site per severity: rclpy refuses a site whose severity changes.
        if level == 'error':
            self.logger.error(text)
        elif level == 'warn':
            self.logger.warn(text)
        else:
            self.logger.info(text)

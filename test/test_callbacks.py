"""Tests of trms_afc.ros.callbacks: guarded callbacks and the throttled core log."""

from types import SimpleNamespace

from std_srvs.srv import Trigger

from trms_afc.ros import callbacks
from trms_afc.ros.callbacks import CallbackGuard
from trms_afc.ros.callbacks import ThrottledLog


class Logger:
    def __init__(self):
        self.lines = []

    def error(self, text, **kwargs):
        self.lines.append(('error', text))

    def warn(self, text, **kwargs):
        self.lines.append(('warn', text))

    def info(self, text, **kwargs):
        self.lines.append(('info', text))


class Context:
    def __init__(self):
        self.up = True

    def ok(self):
        return self.up


def _node():
    logger = Logger()
    return SimpleNamespace(context=Context(), get_logger=lambda: logger, logger=logger)


def _explode(request, response):
    raise RuntimeError('core bug')


def test_an_exception_is_handled_logged_and_answered_with_the_reason():
    node, seen = _node(), []
    guard = CallbackGuard(node, lambda name, err: seen.append((name, str(err))) or 'made safe')
    response = guard.wrap(_explode)(Trigger.Request(), Trigger.Response())
    assert seen == [('_explode', 'core bug')]
    assert (response.success, response.message) == (False, 'made safe')
    level, text = node.logger.lines[0]
    assert level == 'error' and 'exception in _explode (made safe)' in text
    assert 'RuntimeError: core bug' in text


def test_during_shutdown_only_on_shutdown_runs():
    node, seen, stops = _node(), [], []
    node.context.up = False
    guard = CallbackGuard(node, lambda name, err: seen.append(name) or 'x',
                          on_shutdown=lambda: stops.append(1))
    response = guard.wrap(_explode)(Trigger.Request(), Trigger.Response())
    assert (seen, stops, node.logger.lines) == ([], [1], [])
    assert (response.success, response.message) == (False, 'shutting down')


def test_a_skipped_callback_is_not_called():
    node, calls = _node(), []
    why = ['stopping']
    guard = CallbackGuard(node, lambda name, err: 'x', skipped=lambda: why[0])

    def callback(request, response):
        calls.append(1)
        response.success = True
        return response
    wrapped = guard.wrap(callback)
    response = wrapped(Trigger.Request(), Trigger.Response())
    assert (calls, response.success, response.message) == ([], False, 'stopping')
    why[0] = None
    assert wrapped(Trigger.Request(), Trigger.Response()).success and calls == [1]


def test_a_failed_subscription_callback_returns_none():
    assert callbacks.failed_response((object(),), 'why') is None


def test_the_log_throttles_per_key_and_keeps_the_level(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(callbacks.time, 'monotonic', lambda: clock[0])
    logger = Logger()
    log = ThrottledLog(logger)
    log('warn', 'a', key='k')
    log('warn', 'b', key='k')
    log('error', 'c')
    log('info', 'd')
    clock[0] += callbacks.THROTTLE
    log('warn', 'e', key='k')
    assert logger.lines == [('warn', 'a'), ('error', 'c'), ('info', 'd'), ('warn', 'e')]

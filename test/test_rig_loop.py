"""The driver's rig loop: steady-clock deadlines, skips after a stall, prompt stop."""

import os
import sys
import threading
import time

import pytest

from trms_afc.safety.rig_loop import RigLoop
from trms_afc.safety.rig_loop import SWITCH_INTERVAL


def test_ticks_on_absolute_deadlines():
    stamps = []
    loop = RigLoop(0.005, stamps.append).start()
    time.sleep(0.3)
    assert loop.stop()
    # Absolute deadlines: lateness does not accumulate, so ticks plus the deadlines skipped
    # after a stall (a loaded machine) account for the whole time.
    span = stamps[-1] - stamps[0]
    assert len(stamps) - 1 + loop.skipped == pytest.approx(span / 0.005, abs=2)
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


def test_the_time_before_start_is_no_stall():
    # The driver builds its loop, then opens the backend (seconds when kernels compile):
    # last_tick counts from start(), even before the thread's first tick.
    release = threading.Event()

    class HeldLoop(RigLoop):
        def _set_scheduling(self):
            release.wait(5.0)

    loop = HeldLoop(0.01, lambda now: None)
    time.sleep(0.2)
    started = time.monotonic()
    loop.start()
    try:
        assert loop.last_tick >= started
    finally:
        release.set()
        assert loop.stop()


def test_a_stall_skips_deadlines_instead_of_bursting():
    stamps = []

    def tick(now):
        stamps.append(now)
        if len(stamps) == 3:
            time.sleep(0.1)          # 20 periods without a tick
    loop = RigLoop(0.005, tick).start()
    time.sleep(0.2)
    loop.stop()
    assert loop.skipped >= 15
    # A catch-up burst would fire the 20 missed ticks at once; on time, 10 ms hold 2-3
    # (one late tick may be followed closely by the next on its deadline, under load).
    resumed = stamps[3]
    assert sum(1 for t in stamps[3:] if t < resumed + 0.010) <= 4, \
        'no burst of catch-up ticks after the stall'


def test_stop_wakes_the_loop_at_once():
    loop = RigLoop(10.0, lambda now: None).start()
    time.sleep(0.05)
    t = time.monotonic()
    assert loop.stop(timeout=1.0)
    assert time.monotonic() - t < 0.1 and not loop.running and loop.stopping


def test_an_error_in_a_tick_ends_the_loop_and_is_kept(thread_deaths):
    def tick(now):
        raise RuntimeError('broken')
    loop = RigLoop(0.01, tick).start()
    deadline = time.monotonic() + 2.0
    while loop.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not loop.running and isinstance(loop.error, RuntimeError)
    # Kept, and raised on, so that the thread's death shows in the log too.
    assert thread_deaths == [loop.error]


def test_a_period_must_be_positive():
    with pytest.raises(ValueError, match='period'):
        RigLoop(0.0, lambda now: None)


def test_a_loop_that_dies_tells_its_owner(thread_deaths):
    told = []

    def tick(now):
        raise KeyboardInterrupt   # past any Exception guard
    loop = RigLoop(0.01, tick, on_death=told.append).start()
    deadline = time.monotonic() + 2.0
    while loop.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(told) == 1 and isinstance(told[0], KeyboardInterrupt)
    assert thread_deaths == told


def test_start_lowers_the_gil_switch_interval_and_never_raises_it():
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(5e-3)   # Python's default
        loop = RigLoop(0.002, lambda now: None).start()
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL, rel=0.05)
        loop.stop()
        sys.setswitchinterval(SWITCH_INTERVAL / 2)
        loop = RigLoop(0.002, lambda now: None).start()
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL / 2, rel=0.05)
        loop.stop()
    finally:
        sys.setswitchinterval(before)


def _policy_seen(priority):
    seen = []
    loop = RigLoop(0.005, lambda now: seen.append(os.sched_getscheduler(0)),
                   priority=priority).start()
    time.sleep(0.05)
    assert loop.stop() and seen
    return loop, seen


def test_a_priority_gives_the_loop_thread_sched_fifo_or_says_why_not():
    loop, seen = _policy_seen(5)
    if loop.scheduling == 'SCHED_FIFO 5':
        assert set(seen) == {os.SCHED_FIFO}
    else:   # no CAP_SYS_NICE: normal scheduling, with the reason
        assert loop.scheduling.startswith('normal (SCHED_FIFO 5 refused: ')
        assert os.SCHED_FIFO not in seen
    # Only the loop thread: the process' main thread keeps its policy.
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_a_refused_priority_still_ticks(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    loop, seen = _policy_seen(5)
    assert loop.scheduling == ('normal (SCHED_FIFO 5 refused: [Errno 1] Operation not '
                               'permitted)')
    assert len(seen) >= 3


def test_priority_zero_is_normal_and_out_of_range_is_refused():
    loop, seen = _policy_seen(0)
    assert loop.scheduling == 'normal' and set(seen) == {os.SCHED_OTHER}
    with pytest.raises(ValueError, match='loop priority must be in'):
        RigLoop(0.01, lambda now: None, priority=100)

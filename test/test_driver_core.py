"""Check the driver core's one writer, the tick: what it writes, and in time order."""

import time

import pytest

from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import MAX_PENDING
from trms_afc.rig.sim_backend import SimBackend
from trms_afc.schema import driver_parameters
from trms_afc.safety.driver_core import DriverCore


def _core():
    values = {spec.name: spec.default for spec in driver_parameters.DRIVER_PARAMS}
    backend = SimBackend()
    backend.open()
    core = DriverCore(backend, driver_parameters.driver_settings(values), log=lambda *a: None)
    return core, values['slew_rate']


class Settling(SimBackend):
    """A simulated rig that does what a real one does after its zeroing: 0 V until at rest."""

    at_rest = False

    def write(self, u_main, u_tail):
        """Hold 0 V until at rest."""
        return super().write(u_main, u_tail) if self.at_rest else super().write(0.0, 0.0)


def test_a_rig_waiting_for_rest_is_announced_at_each_change_and_on_diagnostics():
    values = {spec.name: spec.default for spec in driver_parameters.DRIVER_PARAMS}
    backend = Settling()
    backend.open()
    logs, changes = [], []
    core = DriverCore(backend, driver_parameters.driver_settings(values),
                      log=lambda level, text, key: logs.append((level, text)),
                      on_state_change=lambda: changes.append(core.diagnostics_values(
                          time.monotonic())['rig_at_rest']))
    core.tick(time.monotonic())
    core.tick(time.monotonic())
    assert changes == [False] and logs[-1][0] == 'warn' and 'rest' in logs[-1][1]
    backend.at_rest = True
    core.tick(time.monotonic())
    core.tick(time.monotonic())
    assert changes == [False, True] and logs[-1][0] == 'info'
    assert core.diagnostics_values(time.monotonic())['rig_at_rest'] is True


def test_the_motors_ramp_from_0_v_when_the_rig_comes_to_rest():
    values = {spec.name: spec.default for spec in driver_parameters.DRIVER_PARAMS}
    backend = Settling()
    backend.open()
    core = DriverCore(backend, driver_parameters.driver_settings(values), log=lambda *a: None)
    core.command((2.0, -2.0))
    for _ in range(5):   # the target is ramped to, but the rig holds 0 V
        time.sleep(0.02)
        core.command((2.0, -2.0))
        core.tick(time.monotonic())
    assert core.applied == (0.0, 0.0)
    backend.at_rest = True
    before = core._last_write
    core.tick(time.monotonic())
    ramp = values['slew_rate'] * (core._last_write - before)
    assert 0.0 < core.applied[0] <= ramp + 1e-9 < 2.0
    assert core.applied[1] == pytest.approx(-core.applied[0])


def test_a_rig_at_rest_from_the_start_announces_nothing():
    core, _ = _core()
    changes = []
    core.on_state_change = lambda: changes.append(1)
    core.tick(time.monotonic())
    assert changes == [] and core.rig_at_rest is True


def test_a_command_reaches_the_rig_at_the_next_tick_and_the_newest_wins():
    core, slew = _core()
    core.tick(time.monotonic())
    assert core.command((1.0, -1.0)) and core.command((2.0, -2.0))
    # Nothing is written between ticks: the effort a tick reports holds until the next one.
    assert core.backend.u == (0.0, 0.0) and core.applied == (0.0, 0.0)
    assert core.counters['commands'] == 2 and core.counters['superseded_commands'] == 1
    first_write = core._last_write
    time.sleep(0.01)
    core.tick(time.monotonic())
    assert core.backend.u == core.applied != (0.0, 0.0)
    assert core.applied[0] == pytest.approx(-core.applied[1])
    # The newest command is the target; the slew limit moved toward it from 0 V by
    # slew * dt, dt measured (a loaded machine may sleep longer than asked).
    assert core.target == (2.0, -2.0)
    assert core.applied[0] == pytest.approx(min(2.0, slew * (core._last_write - first_write)))


def test_the_deadline_runs_from_a_command_s_arrival_and_a_stale_one_is_dropped():
    core, _ = _core()
    core.tick(time.monotonic())
    timeout = core.watchdog.timeout
    now = time.monotonic()
    assert core.command((1.0, 1.0), arrival=now - 0.5 * timeout)
    assert core.watchdog.last_feed == pytest.approx(now - 0.5 * timeout)
    # Older than command_timeout: neither the target nor the deadline moves.
    assert not core.command((2.0, 2.0), arrival=time.monotonic() - 2.0 * timeout)
    assert core.counters['stale_commands'] == 1 and core.target == (1.0, 1.0)
    assert core.watchdog.last_feed == pytest.approx(now - 0.5 * timeout)
    # An arrival in the future (a clock step) counts as now, never as later.
    assert core.command((0.5, 0.5), arrival=time.monotonic() + 10.0)
    assert core.watchdog.last_feed <= time.monotonic()


def test_the_time_before_the_loop_begins_is_no_late_tick_and_no_stall():
    # The node builds the core, then opens the backend (seconds when kernels compile).
    for begin, late in ((False, 1), (True, 0)):
        core, _ = _core()
        time.sleep(0.2)
        if begin:
            core.begin()
        core.tick(time.monotonic())
        assert core.counters['late_ticks'] == late
        assert core.backend.status()['stalls'] == late


def test_a_tick_stamped_before_the_last_write_does_not_write_back_in_time():
    core, slew = _core()
    core.tick(time.monotonic())
    stamped = time.monotonic()            # one tick's 'now', taken before the lock
    time.sleep(0.01)
    core.command((2.0, -2.0))
    core.tick(time.monotonic())           # another tick gets the lock first, later in time
    after = core._last_write
    before = core.applied
    assert after > stamped and before != (0.0, 0.0)
    core.tick(stamped)
    assert core._last_write == after      # not stamped earlier than the last write
    assert core.applied == before         # and the slew limit got dt = 0: no change


def test_a_storm_of_gusts_and_jerks_is_refused_past_max_pending():
    core, _ = _core()
    core.tick(time.monotonic())
    assert core.enable_wind(True, lambda on: 'on')[0]
    answers = [core.inject(what, lambda t: make(time=t + 10.0))
               for what, make in (('gust', Gust), ('jerk', Jerk)) for _ in range(MAX_PENDING + 3)]
    refused = [why for ok, why in answers if not ok]
    assert len(refused) == 6 and all('already scheduled' in why for why in refused)
    assert len(core.backend.jerks) == MAX_PENDING
    assert core.counters['callback_errors'] == 0

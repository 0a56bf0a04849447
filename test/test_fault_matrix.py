"""
The fault-injection matrix of issue 4: one named test per row (docs/safety.md has the table).

Every row runs in the normal test run, each in its own ROS domain (``conftest``). Nodes run
in-process on the harness executor where the test needs to look inside (the applied
voltages are read from the sim backend), as separate processes where the row is about
processes (signals, restarts, the soak). Timing bounds are measured figures plus margin for
this noisy 2-core VM under load; each row prints what it measured (``pytest -s``).

Row 13 runs ``TRMS_SOAK_SECONDS`` seconds (default 120).
"""

from dataclasses import replace
import math
import os
from pathlib import Path
import random
import re
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from hypothesis import given
from hypothesis import HealthCheck
from hypothesis import settings
from hypothesis import strategies as st
import numpy as np
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.base.fields import ParamSpec
from trms_afc.rig import contract
from trms_afc.tools import bringup
from trms_afc.schema import common
from trms_afc.schema import parameters
from trms_afc.ros import messages
from trms_afc.nodes.afc_controller import AfcController
from trms_afc.nodes.reference_generator import ReferenceGenerator
from trms_afc.nodes.trms_monitor import TrmsMonitor
from trms_afc.nodes.trms_driver import TrmsDriver

U_LIMIT = 2.5             # [V] the driver's default
TIMEOUT = 0.1             # [s] command_timeout default
PERIOD = 1.0 / 500.0      # [s] the driver's default tick
SLEW = 100.0              # [V/s] slew_rate default
LATE_MARGIN = 0.06        # [s] scheduling lateness allowed on this loaded 2-core VM
SOAK_SECONDS = float(os.environ.get('TRMS_SOAK_SECONDS', '120'))
# Fuzzing at scale (issue 15): TRMS_FUZZ_LONG=1 (scripts/fuzz_long.sh) runs rows 11, 12 and
# 14 with 10 000 parameter sets, 100 000 messages and 100 000 service calls.
FUZZ_LONG = os.environ.get('TRMS_FUZZ_LONG') == '1'
PARAMETER_EXAMPLES = 10_000 if FUZZ_LONG else 300
MESSAGE_EXAMPLES = 100_000 if FUZZ_LONG else 300
STORM_CALLS = 100_000 if FUZZ_LONG else 3_000
HUGE_EVERY = 1_000 if FUZZ_LONG else 100   # every so many examples, a 10^6-entry array too
STREAM = messages.PUBLISHER_QOS['stream']
RELIABLE = messages.PUBLISHER_QOS['reliable']


def report(row: str, **figures) -> None:
    """Print a row's measured figures (shown with ``pytest -s``)."""
    text = ', '.join(f'{k} {v:.4g}' if isinstance(v, float) else f'{k} {v}'
                     for k, v in figures.items())
    print(f'\n[matrix] {row}: {text}')


class WriteLog:
    """Every voltage the driver hands the backend, with the driver's time of that write."""

    def __init__(self, driver):
        self.driver = driver
        self.rows = []   # (driver time [s], u_main, u_tail, command age [s], pitch, yaw)
        backend = driver.backend
        write, stop = backend.write, backend.safe_stop

        def logged_write(u_main, u_tail):
            out = write(u_main, u_tail)
            self._record()
            return out

        def logged_stop():
            stop()
            self._record()
        backend.write = logged_write
        backend.safe_stop = logged_stop
        self.ticks = []
        tick = driver.core.loop.tick

        def logged_tick(now):
            self.ticks.append(now)
            return tick(now)
        driver.core.loop.tick = logged_tick

    def lateness(self, t: float) -> float:
        """Return how late [s] the tick at ``t`` came after its previous one (0: on time)."""
        ticks = np.array(self.ticks)
        i = np.searchsorted(ticks, t)
        if i == 0 or i >= len(ticks):
            return 0.0
        return max(0.0, float(ticks[i] - ticks[i - 1]) - PERIOD)

    def _record(self):
        d = self.driver
        u = d.backend.u
        s = d.core.sample
        self.rows.append((d.core._last_write, u[0], u[1], d.core.watchdog.age(d.core._last_write),
                          s.pitch if s else 0.0, s.yaw if s else 0.0))

    def array(self) -> np.ndarray:
        """Return the rows as an (n, 6) array."""
        return np.array(self.rows, dtype=float).reshape(-1, 6)


def make_driver(h, **overrides):
    """Add a driver with parameter ``overrides`` (name with '.' as '__') to harness ``h``."""
    params = [Parameter(k.replace('__', '.'), value=v) for k, v in overrides.items()]
    return h.add(TrmsDriver(context=h.context, namespace=h.namespace,
                            parameter_overrides=params))


def command(data) -> Float64MultiArray:
    """Build a voltage_command."""
    return Float64MultiArray(data=[float(v) for v in data])


def publish_at(h, name: str, msg_type, make, rate_hz: float, qos=STREAM):
    """Publish ``make()`` on ``name`` from the probe at ``rate_hz``; return the timer."""
    pub = h.probe.create_publisher(msg_type, name, qos)
    state = {'on': True}

    def tick():
        if state['on']:
            pub.publish(make())
    timer = h.probe.create_timer(1.0 / rate_hz, tick)
    timer.state = state
    timer.publisher = pub
    return timer


def wait(h, seconds: float) -> None:
    """Spin the harness for ``seconds``."""
    h.spin_until(lambda: False, seconds)


# --- row 1 ------------------------------------------------------------------------------

def test_row01_nan_inf_wrong_length(harness):
    driver = make_driver(harness)
    log = WriteLog(driver)
    for _ in range(200):                 # ramp up at slew_rate with a live stream
        driver._on_voltage_command(command([1.0, -1.0]))
        if driver.backend.u == (1.0, -1.0):
            break
        time.sleep(0.002)
    held = driver.backend.u
    assert held == (1.0, -1.0)
    bad = [[math.nan, 0.0], [0.0, math.inf], [-math.inf, 1.0], [1.0], [], [1.0, 2.0, 3.0],
           [math.nan] * 2]
    for data in bad:
        driver._on_voltage_command(command([1.0, -1.0]))     # the stream goes on
        driver._on_voltage_command(Float64MultiArray(data=data))
        assert driver.backend.u == held
        driver._on_tick()
        assert driver.backend.u == held
    assert driver.core.counters['dropped_commands'] == len(bad)
    pub = harness.probe.create_publisher(Float64MultiArray, 'voltage_command', STREAM)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    for data in bad:
        pub.publish(Float64MultiArray(data=data))
        wait(harness, 0.003)
    assert harness.spin_until(lambda: driver.core.counters['dropped_commands'] >= len(bad) + 3)
    rows = log.array()
    assert np.all(np.isfinite(rows[:, 1:3])) and np.all(np.abs(rows[:, 1:3]) <= U_LIMIT)
    assert driver.core.safety.state.value == 'ACTIVE'
    report('row 1', dropped=driver.core.counters['dropped_commands'], held_volts=held,
           non_finite_written=int(np.sum(~np.isfinite(rows[:, 1:3]))))


# --- row 2 ------------------------------------------------------------------------------

def test_row02_huge_voltages_are_clamped(harness):
    driver = make_driver(harness)
    log = WriteLog(driver)
    timer = publish_at(harness, 'voltage_command', Float64MultiArray,
                       lambda: command(random.choice([(1e6, -1e6), (-1e6, 1e6), (1e300, 0.0)])),
                       500.0)
    assert harness.spin_until(lambda: driver.core.counters['commands'] > 100, 5.0)
    timer.state['on'] = False
    wait(harness, 0.2)      # the last commands in flight reach a tick
    rows = log.array()
    peak = float(np.max(np.abs(rows[:, 1:3])))
    assert peak <= U_LIMIT
    c = driver.core.counters
    # Every command that reached the rig was clamped; the others were superseded at once.
    assert c['clamped_commands'] == c['commands'] - c['superseded_commands'] > 0
    report('row 2', commands=c['commands'], applied_commands=c['clamped_commands'],
           max_abs_applied_V=peak)


# --- row 3 ------------------------------------------------------------------------------

def test_row03_step_to_max_is_slew_limited(harness):
    driver = make_driver(harness)
    log = WriteLog(driver)
    driver._on_voltage_command(command((0.0, 0.0)))     # from 0 V, as written
    publish_at(harness, 'voltage_command', Float64MultiArray, lambda: command((U_LIMIT, -U_LIMIT)),
               500.0)
    assert harness.spin_until(lambda: driver.backend.u == (U_LIMIT, -U_LIMIT), 3.0)
    rows = log.array()
    start = max(0, np.argmax(np.abs(rows[:, 1]) > 0.0) - 1)
    rows = rows[start:]
    dt = np.diff(rows[:, 0])
    du = np.abs(np.diff(rows[:, 1:3], axis=0)).max(axis=1)
    assert np.all(du <= SLEW * dt + 1e-9), 'a change beyond slew_rate * dt'
    # Per driver period: the change between writes at least one period apart.
    t = rows[:, 0]
    j = np.searchsorted(t, t + PERIOD)
    ok = j < len(t)
    per_period = np.abs(rows[j[ok], 1] - rows[ok, 1]) / (t[j[ok]] - t[ok]) * PERIOD
    ramp = float(t[np.argmax(rows[:, 1] >= U_LIMIT)] - t[0])
    assert ramp >= U_LIMIT / SLEW - 1e-6
    rate = float(np.max(du[dt > 0] / dt[dt > 0]))
    report('row 3', max_rate_V_per_s=rate, max_change_per_period_V=float(per_period.max()),
           limit_per_period_V=SLEW * PERIOD, ramp_0_to_max_s=ramp)


# --- row 4 ------------------------------------------------------------------------------

def test_row04_commands_stop(harness, capfd):
    driver = make_driver(harness)
    log = WriteLog(driver)
    timer = publish_at(harness, 'voltage_command', Float64MultiArray, lambda: command((1.0, 0.5)),
                       500.0)
    assert harness.spin_until(lambda: driver.backend.u == (1.0, 0.5), 3.0)
    delays, lateness = [], []
    for _ in range(3):
        timer.state['on'] = False
        assert harness.spin_until(lambda: driver.backend.u == (0.0, 0.0), 2.0)
        last = driver.core.watchdog.last_feed
        wait(harness, 0.3)
        rows = log.array()
        after = rows[rows[:, 0] > last]
        zero = after[(after[:, 1] == 0.0) & (after[:, 2] == 0.0)][0, 0]
        assert np.all(after[after[:, 0] > zero][:, 1:3] == 0.0)
        delays.append(zero - last)
        lateness.append(log.lateness(zero))
        timer.state['on'] = True    # recovery
        assert harness.spin_until(lambda: driver.backend.u == (1.0, 0.5), 2.0)
    # 0 V at the first tick after the timeout: within one period, plus that tick's own
    # lateness (the OS's, not the driver's; reported).
    for d, late in zip(delays, lateness):
        assert d <= TIMEOUT + PERIOD + late + 1e-3, (delays, lateness)
    assert driver.core.counters['watchdog_trips'] == 3
    wait(harness, 0.05)
    err = capfd.readouterr().err
    warnings = err.count('no valid voltage_command')
    assert warnings in (0, 3), err[-2000:]   # 0: rcutils output not captured here
    report('row 4', zero_volts_after_last_command_s=[round(float(d), 4) for d in delays],
           bound_s=TIMEOUT + PERIOD, tick_lateness_s=[round(v, 4) for v in lateness],
           trips=driver.core.counters['watchdog_trips'], warnings=warnings)


# --- row 5 ------------------------------------------------------------------------------

class ImpairedLink:
    """
    Relays a topic: in 'impaired' mode 50 % drops, delayed (reordered) samples and bursts.

    A passed sample is delayed by 5-40 ms with probability 0.3 (so newer ones overtake it:
    reordered stamps); about every 0.2 s everything is held for 20-80 ms and released at
    once (a burst). 'blackout' drops everything.
    """

    def __init__(self, node, msg_type, src: str, dst: str, seed: int):
        self.rng = random.Random(seed)
        self.mode = 'pass'
        self.held = []
        self.hold_until = 0.0
        self.delayed = []   # (due, msg)
        self.pub = node.create_publisher(msg_type, dst, STREAM)
        node.create_subscription(msg_type, src, self._on_msg, messages.SUBSCRIPTION_QOS)
        node.create_timer(0.002, self._on_timer)

    def _on_msg(self, msg) -> None:
        if self.mode == 'blackout' or (self.mode == 'impaired' and self.rng.random() < 0.5):
            return
        if self.mode == 'impaired':
            if time.monotonic() < self.hold_until:
                self.held.append(msg)
                return
            if self.rng.random() < 0.3:
                self.delayed.append((time.monotonic() + self.rng.uniform(0.005, 0.04), msg))
                return
        self.pub.publish(msg)

    def _on_timer(self) -> None:
        now = time.monotonic()
        due = [m for t, m in self.delayed if t <= now or self.mode != 'impaired']
        self.delayed = [(t, m) for t, m in self.delayed if t > now and self.mode == 'impaired']
        for msg in due:
            self.pub.publish(msg)
        if self.held and now >= self.hold_until:
            for msg in self.held:
                self.pub.publish(msg)
            self.held = []
        if self.mode == 'impaired' and now >= self.hold_until and self.rng.random() < 0.01:
            self.hold_until = now + self.rng.uniform(0.02, 0.08)


def test_row05_drops_bursts_reordered(harness):
    driver = make_driver(harness)
    controller = harness.add(AfcController(
        context=harness.context, namespace=harness.namespace,
        cli_args=['--ros-args', '-r', 'voltage_command:=voltage_command_raw',
                  '-r', 'joint_states:=joint_states_impaired']))
    reference = harness.add(ReferenceGenerator(
        context=harness.context, namespace=harness.namespace, parameter_overrides=[
            Parameter('pitch.kind', value='step'), Parameter('pitch.amplitude', value=0.2),
            Parameter('pitch.start', value=0.5), Parameter('yaw.kind', value='step'),
            Parameter('yaw.amplitude', value=0.3), Parameter('yaw.start', value=0.5)]))
    relay = harness.add(rclpy.create_node('relay', context=harness.context,
                                          namespace=harness.namespace))
    links = [ImpairedLink(relay, Float64MultiArray, 'voltage_command_raw', 'voltage_command', 1),
             ImpairedLink(relay, JointState, 'joint_states', 'joint_states_impaired', 2)]
    log = WriteLog(driver)
    arrivals = []
    on_command = driver._on_voltage_command

    def recorded(msg, arrival=None):
        arrivals.append(time.monotonic() if arrival is None else arrival)
        on_command(msg, arrival)
    driver._on_voltage_command = recorded
    driver._command_sub.callback = driver.guard.wrap(recorded)
    track = []

    def sample():
        truth = driver.backend.truth()
        track.append((time.monotonic(), reference.axes['pitch'].filter.state[0], truth.pitch,
                      reference.axes['yaw'].filter.state[0], truth.yaw))
    harness.probe.create_timer(0.02, sample)
    assert harness.spin_until(lambda: driver.backend.u != (0.0, 0.0), 10.0)
    t0 = time.monotonic()
    phases = (('pass', 3.0), ('impaired', 3.0), ('blackout', 0.3), ('pass', 3.5))
    for mode, seconds in phases:
        for link in links:
            link.mode = mode
        wait(harness, seconds)
    rows = log.array()
    rows = rows[rows[:, 0] >= t0]
    driven = np.any(rows[:, 1:3] != 0.0, axis=1)
    max_age = float(np.max(rows[driven, 3]))
    assert max_age <= TIMEOUT, 'a command older than command_timeout was applied'
    gaps = np.diff(np.array(arrivals))
    # Only gaps inside the measured window: rows before t0 were dropped above, so a start-up
    # hiccup before t0 would be matched with the blackout's 0 V seconds later.
    arrived = np.array(arrivals)
    gap_at = (gaps > TIMEOUT) & (arrived[:-1] >= t0)
    latencies, lateness = [], []
    for a, back in zip(arrived[:-1][gap_at], arrived[1:][gap_at]):
        # A gap that began with the motors at 0 V already (an earlier trip that commands
        # did not lift yet, under load) has nothing left to stop.
        before = rows[rows[:, 0] <= a + TIMEOUT]
        if not len(before) or not np.any(before[-1, 1:3] != 0.0):
            continue
        # Nor one the driver's loop did not tick through: with commands stamped on arrival
        # by the middleware, a stall of the driver's whole process (CI at d8d2a1f, the
        # controller's process stalled 287 ms at the same time) shows as a gap, but the loop
        # next ran with a fresh command; the firmware's watchdog is the rig's guard there.
        if not np.any((rows[:, 0] > a + TIMEOUT) & (rows[:, 0] <= back)):
            continue
        later = rows[(rows[:, 0] > a + TIMEOUT) & ~driven]
        if len(later):
            latencies.append(float(later[0, 0] - a))
            lateness.append(log.lateness(later[0, 0]))
    assert latencies
    for d, late in zip(latencies, lateness):
        assert d <= TIMEOUT + PERIOD + late + 1e-3, (latencies, lateness)
    tr = np.array(track)
    final = tr[tr[:, 0] >= tr[-1, 0] - 1.5]
    e_pitch = float(np.max(np.abs(final[:, 1] - final[:, 2])))
    e_yaw = float(np.max(np.abs(final[:, 3] - final[:, 4])))
    assert e_pitch < 0.06 and e_yaw < 0.06, (e_pitch, e_yaw)
    assert controller.counters['reordered_joint_states'] > 0
    report('row 5', gaps_over_timeout=len(latencies),
           max_zero_volt_latency_s=max(latencies), bound_s=TIMEOUT + PERIOD,
           max_tick_lateness_s=max(lateness),
           max_applied_command_age_s=max_age,
           watchdog_trips=driver.core.counters['watchdog_trips'],
           reordered_joint_states=controller.counters['reordered_joint_states'],
           stale_episodes=controller.counters['stale_episodes'],
           final_max_error_pitch=e_pitch, final_max_error_yaw=e_yaw)


# --- row 6 ------------------------------------------------------------------------------

def _place(driver, pitch=0.0, yaw=0.0):
    """Put the simulated beam at (pitch, yaw); a teleport, not a fault."""
    with driver.core.lock:   # as the rig loop's own ticks are
        driver.backend.plant.x = (pitch, 0.0, yaw, 0.0, 0.0, 0.0, 0.0)
        driver.backend._reading = None
        driver.core.faults.restart()
        driver._on_tick()
    assert driver.core.safety.state.value == 'ACTIVE'


def test_row06_soft_stops_cut_outward_pushes(harness):
    driver = make_driver(harness, slew_rate=1e5)
    for pitch, yaw, u, allowed in (
            (1.05, 0.0, (2.0, 1.0), (0.0, 1.0)), (1.05, 0.0, (-2.0, 1.0), (-2.0, 1.0)),
            (-1.05, 0.0, (-2.0, 0.0), (0.0, 0.0)), (0.0, 2.9, (1.0, 2.0), (1.0, 0.0)),
            (0.0, -2.9, (1.0, -2.0), (1.0, 0.0)), (0.0, -2.9, (1.0, 2.0), (1.0, 2.0))):
        # The rig loop waits while the beam is placed and commanded: a stall of this
        # thread under load would let the beam fall back inside the stop first (row 6
        # failed on it once, at a load of 5 on 2 cores).
        with driver.core.lock:
            _place(driver, pitch, yaw)
            time.sleep(0.001)   # a write with dt > 0 for the slew limit
            driver._on_voltage_command(command(u))
            driver._on_tick()     # a command reaches the rig at the next tick
            assert driver.backend.u == allowed, (pitch, yaw, u)
    # Open loop: full voltage pushes both axes through lowered soft stops.
    driver.set_parameters([Parameter('soft_limits.pitch_max', value=0.3),
                           Parameter('soft_limits.yaw_max', value=0.5),
                           Parameter('slew_rate', value=SLEW)])
    _place(driver)
    log = WriteLog(driver)
    publish_at(harness, 'voltage_command', Float64MultiArray, lambda: command((U_LIMIT, U_LIMIT)),
               500.0)
    assert harness.spin_until(lambda: driver.core.counters['soft_limit_cuts'] > 500, 10.0)
    wait(harness, 1.0)
    rows = log.array()
    outward_pitch = rows[(rows[:, 4] >= 0.3) & (rows[:, 1] > 0.0)]
    outward_yaw = rows[(rows[:, 5] >= 0.5) & (rows[:, 2] > 0.0)]
    assert len(outward_pitch) == 0 and len(outward_yaw) == 0
    report('row 6', writes=len(rows), past_stop_writes=int(np.sum(rows[:, 4] >= 0.3)),
           outward_applied=len(outward_pitch) + len(outward_yaw),
           max_pitch_past_stop_rad=float(rows[:, 4].max() - 0.3),
           max_yaw_past_stop_rad=float(rows[:, 5].max() - 0.5))


# --- row 7 ------------------------------------------------------------------------------

class ReadInjector:
    """Replace what the backend's ``read`` returns: ``fn(reading)``, or raise."""

    def __init__(self, driver):
        self.fn = None
        self.times = 0      # apply fn this many reads (-1: until cleared)
        read = driver.backend.read

        def injected():
            r = read()
            if self.fn is None or self.times == 0:
                return r
            self.times -= 1 if self.times > 0 else 0
            return self.fn(r)
        driver.backend.read = injected

    def set(self, fn, times=-1):
        """Apply ``fn`` to the next ``times`` reads (-1: until ``clear``)."""
        self.fn, self.times = fn, times

    def clear(self):
        """Stop injecting."""
        self.fn, self.times = None, 0


def _fault_after(h, driver, inject, fn, times=-1, timeout=3.0):
    t = time.monotonic()
    inject.set(fn, times)
    assert h.spin_until(lambda: driver.core.safety.state.value == 'FAULT', timeout), fn
    assert driver.backend.u == (0.0, 0.0)
    return time.monotonic() - t, driver.core.safety.fault_reason


def _reset(h):
    return h.call(Trigger, 'trms_driver/reset', Trigger.Request())


def test_row07_spike_frozen_nan_backend_error(harness):
    driver = make_driver(harness, fault__frozen_time=0.3)
    inject = ReadInjector(driver)
    publish_at(harness, 'voltage_command', Float64MultiArray, lambda: command((1.5, 0.8)), 200.0)
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 0.8), 3.0)
    results = {}

    def stays_faulted():
        wait(harness, 0.2)
        assert driver.core.safety.state.value == 'FAULT' and driver.backend.u == (0.0, 0.0)
        assert driver.core.counters['rejected_commands'] > 0

    # A one-sample spike: latched although the data is good again at once.
    results['spike'] = _fault_after(harness, driver, inject,
                                    lambda r: replace(r, pitch=r.pitch + 0.5), times=1)
    stays_faulted()
    assert _reset(harness).success
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 0.8), 3.0)
    # A frozen encoder while the motors drive.
    frozen = driver.backend.read()
    results['frozen'] = _fault_after(harness, driver, inject, lambda r: frozen)
    stays_faulted()
    inject.clear()
    assert _reset(harness).success
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 0.8), 3.0)
    # NaN: reset refused while it persists.
    results['nan'] = _fault_after(harness, driver, inject, lambda r: replace(r, yaw=math.nan))
    refused = _reset(harness)
    assert not refused.success and 'non-finite' in refused.message
    inject.clear()
    assert _reset(harness).success
    # The backend fails (after its own retries): FAULT, reset refused while it still fails.
    error = getattr(contract, 'BackendError', RuntimeError)

    def failing(r):
        raise error('encoder card not answering')
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 0.8), 3.0)
    results['backend_error'] = _fault_after(harness, driver, inject, failing)
    refused = _reset(harness)
    assert not refused.success and 'backend still failing' in refused.message
    inject.clear()
    assert _reset(harness).success
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 0.8), 3.0)
    assert driver.core.counters['faults'] == 4
    report('row 7', **{f'{k}_to_fault_s': round(v[0], 4) for k, v in results.items()})
    for k, v in results.items():
        print(f'[matrix] row 7 {k}: {v[1]}')


# --- row 8 ------------------------------------------------------------------------------

def test_row08_estop_mid_motion_and_rogue_release(harness):
    driver = make_driver(harness)
    log = WriteLog(driver)
    publish_at(harness, 'voltage_command', Float64MultiArray, lambda: command((1.5, 1.0)), 500.0)
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 1.0), 3.0)
    engaged = harness.call(SetBool, 'trms_driver/estop', SetBool.Request(data=True))
    t_engaged = time.monotonic()
    assert engaged.success and driver.backend.u == (0.0, 0.0)
    rogue = publish_at(harness, 'estop', Bool, lambda: Bool(data=False), 100.0, RELIABLE)
    released = harness.call(SetBool, 'trms_driver/estop', SetBool.Request(data=False))
    assert not released.success
    wait(harness, 0.5)
    rows = log.array()
    after = rows[rows[:, 0] >= t_engaged]
    assert np.all(after[:, 1:3] == 0.0) and driver.core.safety.state.value == 'ESTOP'
    assert driver.core.counters['ignored_estop_releases'] > 10
    assert driver.core.counters['rejected_commands'] > 100
    assert _reset(harness).success
    assert harness.spin_until(lambda: driver.backend.u == (1.5, 1.0), 3.0)
    # The hardware button bridge: true engages; reset refused while the button is held.
    rogue.state['on'] = False
    button = harness.probe.create_publisher(Bool, 'estop', RELIABLE)
    button.publish(Bool(data=True))
    assert harness.spin_until(lambda: driver.core.safety.state.value == 'ESTOP', 2.0)
    assert driver.backend.u == (0.0, 0.0)
    held = _reset(harness)
    assert not held.success and 'still pressed' in held.message
    button.publish(Bool(data=False))
    wait(harness, 0.1)
    assert driver.core.safety.state.value == 'ESTOP'
    assert _reset(harness).success
    report('row 8', zero_volt_writes_while_latched=len(after),
           ignored_releases=driver.core.counters['ignored_estop_releases'],
           rejected_commands=driver.core.counters['rejected_commands'])


# --- row 9 ------------------------------------------------------------------------------

def _node_process(node: str, namespace: str, log_path: Path, extra=()) -> subprocess.Popen:
    module = bringup.NODES[node][0]
    cmd = [sys.executable, '-m', f'trms_afc.nodes.{module}', '--ros-args', '-r',
           f'__ns:={namespace}'] + list(extra)
    log = open(log_path, 'wb')
    return subprocess.Popen(cmd, env=dict(os.environ), stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


FRESH = 0.05   # [s] a topic counts as flowing when its last message is younger than this
# The first 0 V of the way out (halt), not the backend's close after the teardown.
STOPPED = re.compile(r'halt \(SIG[A-Z]+\): 0 V written, backend stopped \(monotonic ([0-9.]+) s\)')


def test_row09_signals_driver_and_kill_controller(harness, tmp_path):
    ns = harness.namespace
    drivers = {sig: _node_process('trms_driver', f'{ns}/{sig.name.lower()}',
                                  tmp_path / f'driver_{sig.name}.log')
               for sig in (signal.SIGINT, signal.SIGTERM)}
    controller = _node_process('afc_controller', ns, tmp_path / 'controller.log')
    try:
        driver = make_driver(harness)
        harness.add(ReferenceGenerator(context=harness.context, namespace=ns))
        applied = {}
        for sig in drivers:
            sub_ns = f'{ns}/{sig.name.lower()}'
            publish_at(harness, f'{sub_ns}/voltage_command', Float64MultiArray,
                       lambda: command((1.5, 1.0)), 200.0)

            def on_diag(msg, sig=sig):
                for s in msg.status:
                    values = {kv.key: kv.value for kv in s.values}
                    if 'u_main' in values:
                        applied[sig] = float(values['u_main'])
            harness.probe.create_subscription(DiagnosticArray, f'{sub_ns}/diagnostics',
                                              on_diag, 10)
        assert harness.spin_until(lambda: all(applied.get(s, 0.0) > 1.0 for s in drivers)
                                  and driver.backend.u != (0.0, 0.0), 30.0), applied
        delays = {}
        for sig, proc in drivers.items():
            t = time.monotonic()
            proc.send_signal(sig)
            assert proc.wait(timeout=10.0) == 0
            text = (tmp_path / f'driver_{sig.name}.log').read_text()
            found = STOPPED.search(text)
            assert found, text[-2000:]
            delays[sig.name] = float(found.group(1)) - t
        t = time.monotonic()
        controller.send_signal(signal.SIGKILL)
        assert harness.spin_until(lambda: driver.backend.u == (0.0, 0.0), 2.0)
        delays['SIGKILL controller'] = time.monotonic() - t
    finally:
        for proc in list(drivers.values()) + [controller]:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert delays['SIGINT'] <= TIMEOUT and delays['SIGTERM'] <= TIMEOUT, delays
    assert delays['SIGKILL controller'] <= TIMEOUT + PERIOD + LATE_MARGIN, delays
    report('row 9', **{f'{k}_to_0V_s': round(v, 4) for k, v in delays.items()})


# --- row 10 -----------------------------------------------------------------------------

def _tracking(monitor) -> float:
    v = monitor.latest
    return max(abs(v['ref_pitch'] - v['pitch']), abs(v['ref_yaw'] - v['yaw']))


def test_row10_restarts_recover_by_themselves(ros_context, ros_env, tmp_path):
    ns = ros_env.namespace
    reference = ['--ros-args', '-r', f'__ns:={ns}', '-p', 'pitch.kind:=step',
                 '-p', 'pitch.start:=0.5', '-p', 'yaw.kind:=step', '-p', 'yaw.amplitude:=0.3',
                 '-p', 'yaw.start:=0.5']
    procs = {'trms_driver': _node_process('trms_driver', ns, tmp_path / 'd0.log'),
             'afc_controller': _node_process('afc_controller', ns, tmp_path / 'c0.log'),
             'reference_generator': subprocess.Popen(
                 [sys.executable, '-m', 'trms_afc.nodes.reference_generator'] + reference,
                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)}
    monitor = TrmsMonitor(printer=None, context=ros_context, namespace=ns)
    executor = bringup.make_executor(ros_context)
    executor.add_node(monitor)

    def spin_until(predicate, timeout):
        deadline = time.monotonic() + timeout
        bringup.spin(executor, until=lambda: predicate() or time.monotonic() > deadline,
                     slice_sec=0.02)
        return predicate()

    def recovered(since, bound=0.06, hold=0.5):
        """Seconds from ``since`` until tracking stays within ``bound`` for ``hold`` s."""
        state = {'good_since': None}

        def good():
            # Commands and joint states flowing now: a sample that a killed process left
            # queued can arrive after ``since``, but it cannot keep arriving.
            now = time.monotonic()
            ok = (_tracking(monitor) < bound and since < monitor.latest['t_js'] > now - FRESH
                  and since < monitor.latest['t_cmd'] > now - FRESH)
            if not ok:
                state['good_since'] = None
            elif state['good_since'] is None:
                state['good_since'] = now
            return ok and now - state['good_since'] >= hold
        assert spin_until(good, 25.0), (sorted(times), monitor.latest)
        return state['good_since'] - since

    monitor.latest.update(t_js=0.0, t_cmd=0.0)   # arrival times, from processes alive now
    monitor.create_subscription(JointState, 'joint_states',
                                lambda m: monitor.latest.update(t_js=time.monotonic()),
                                messages.SUBSCRIPTION_QOS)
    monitor.create_subscription(Float64MultiArray, 'voltage_command',
                                lambda m: monitor.latest.update(t_cmd=time.monotonic()),
                                messages.SUBSCRIPTION_QOS)
    times = {}
    try:
        times['start'] = recovered(time.monotonic())
        procs['afc_controller'].send_signal(signal.SIGKILL)
        procs['afc_controller'].wait()
        t = time.monotonic()   # no command can come from the dead process after this
        procs['afc_controller'] = _node_process('afc_controller', ns, tmp_path / 'c1.log')
        times['controller_restart'] = recovered(t)
        t = time.monotonic()
        procs['trms_driver'].send_signal(signal.SIGTERM)
        assert procs['trms_driver'].wait(timeout=10.0) == 0
        procs['trms_driver'] = _node_process('trms_driver', ns, tmp_path / 'd1.log')
        times['driver_restart'] = recovered(t)
    finally:
        codes = bringup.stop_children(procs, timeout=5.0)
        monitor.destroy_node()
    assert codes['trms_driver'] == 0 and codes['afc_controller'] == 0, codes
    report('row 10', **{f'{k}_to_tracking_s': round(v, 2) for k, v in times.items()})


# --- row 11 -----------------------------------------------------------------------------

def _values(spec):
    """Values worth trying for ``spec``: any type, the range ends and just past them."""
    edges = [spec.default] + list(spec.choices)
    for bound in (spec.min, spec.max):
        if bound is not None and spec.type in (float, int):
            edges += [spec.type(bound), bound - 1e-6, bound + 1e-6, spec.type(bound) - 1,
                      spec.type(bound) + 1]
    inside = st.floats(spec.min, spec.max) if spec.type is float and spec.min is not None \
        else st.sampled_from(edges)
    return st.one_of(st.sampled_from(edges), inside, inside,
                     st.floats(allow_nan=True, allow_infinity=True),
                     st.integers(-2 ** 63, 2 ** 63 - 1), st.booleans(), st.text(max_size=6))


# rclpy's own parameters on every node, fuzzed beside the declared ones.
STANDARD = [ParamSpec('use_sim_time', bool, False, read_only=True),
            ParamSpec('start_type_description_service', bool, True, read_only=True)]
DOCUMENTED_STATES = ('ACTIVE', 'ESTOP', 'FAULT')


def test_row11_parameter_fuzzing(harness):
    nodes = [make_driver(harness),
             harness.add(AfcController(context=harness.context, namespace=harness.namespace)),
             harness.add(ReferenceGenerator(context=harness.context,
                                            namespace=harness.namespace))]
    counts = {'accepted': 0, 'rejected': 0, 'standard': 0}

    @settings(max_examples=PARAMETER_EXAMPLES, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.data())
    def fuzz(data):
        node = data.draw(st.sampled_from(nodes))
        specs = parameters.SCHEMAS[node.get_name()]
        spec = data.draw(st.sampled_from(list(specs) + STANDARD))
        value = data.draw(_values(spec))
        before = dict(node.params)
        if spec in STANDARD:
            # use_sim_time may only be set to what it is (False); the other is read-only.
            expect = spec.name == 'use_sim_time' and value is False
            counts['standard'] += 1
        else:
            expect = not spec.read_only and common.reject_reason(
                specs, node.params, {spec.name: value},
                parameters.CHECKS[node.get_name()]) is None
        result = node.set_parameters([Parameter(spec.name, value=value)])[0]
        assert result.successful == expect, (spec.name, value, result.reason)
        counts['accepted' if expect else 'rejected'] += 1
        if expect and spec not in STANDARD:
            assert node.params[spec.name] == value
        elif not expect:
            assert result.reason and node.params == before
        assert not node.get_clock().ros_time_is_active
        node._on_tick()   # still runs with whatever was accepted
        if node is nodes[0]:
            assert nodes[0].core.safety.state.value in DOCUMENTED_STATES
            assert all(math.isfinite(v) and abs(v) <= U_LIMIT for v in nodes[0].backend.u)

    fuzz()
    assert nodes[0].core.counters['callback_errors'] == 0
    assert nodes[1].counters['callback_errors'] == 0
    assert counts['accepted'] > 0 and counts['rejected'] > 0 and counts['standard'] > 0
    report('row 11', examples=PARAMETER_EXAMPLES, **counts)


# --- row 12 -----------------------------------------------------------------------------

FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([5e-324, -5e-324, 2.2250738585072014e-308, 1e-310]))
HUGE = Float64MultiArray(data=[1.0] * 1_000_000)
NAMES = st.lists(st.sampled_from(['pitch', 'yaw', 'roll', '', 'PITCH']), max_size=4)


class Recorder:
    """Stands in for a publisher: keeps what is published."""

    def __init__(self):
        self.msgs = []

    def publish(self, msg):
        """Keep ``msg``."""
        self.msgs.append(msg)


def test_row12_message_fuzzing(harness):
    driver = make_driver(harness, fault__frozen_time=0.0)
    controller = harness.add(AfcController(context=harness.context, namespace=harness.namespace))
    recorder = Recorder()
    controller._command_pub = recorder
    controller._on_joint_state(JointState(name=['pitch', 'yaw'], position=[0.0, 0.0]))
    controller._on_reference(JointState(name=['pitch', 'yaw'], position=[0.2, 0.1]))
    counts = {'commands': 0, 'joint_states': 0, 'huge': 0}
    huge_joint_state = JointState(name=['pitch', 'yaw'] * 500_000,
                                  position=[0.1] * 1_000_000)

    @settings(max_examples=MESSAGE_EXAMPLES, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(FLOATS, max_size=4), NAMES, st.lists(FLOATS, max_size=4),
           st.lists(FLOATS, max_size=4), st.lists(FLOATS, max_size=4),
           st.integers(0, 2 ** 31 - 1), st.integers(0, 999_999_999), st.booleans())
    def fuzz(volts, names, position, velocity, effort, sec, nanosec, as_reference):
        if counts['commands'] % HUGE_EVERY == HUGE_EVERY - 1:
            driver._on_voltage_command(HUGE)
            controller._on_joint_state(huge_joint_state)
            counts['huge'] += 1
        driver._on_voltage_command(Float64MultiArray(data=volts))
        driver._on_tick()
        u = driver.backend.u
        assert all(math.isfinite(v) and abs(v) <= U_LIMIT for v in u), u
        msg = JointState(name=names, position=position, velocity=velocity, effort=effort)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        (controller._on_reference if as_reference else controller._on_joint_state)(msg)
        controller.state_watchdog.feed(time.monotonic())   # keep it commanding
        controller._on_tick()
        counts['commands'] += 1
        counts['joint_states'] += 1

    fuzz()
    published = [list(m.data) for m in recorder.msgs]
    assert published, 'the controller never commanded'
    assert all(len(d) == 2 and all(math.isfinite(v) and abs(v) <= U_LIMIT for v in d)
               for d in published)
    assert driver.core.safety.state.value == 'ACTIVE'
    assert driver.core.counters['callback_errors'] == 0
    assert controller.counters['callback_errors'] == 0
    assert counts['huge'] > 0
    report('row 12', huge_arrays=counts['huge'], fuzzed_commands=counts['commands'],
           fuzzed_joint_states=counts['joint_states'], published=len(published),
           dropped_commands=driver.core.counters['dropped_commands'],
           dropped_joint_states=controller.counters['dropped_joint_states'],
           max_abs_published_V=max(max(abs(v) for v in d) for d in published))


# --- row 14 -----------------------------------------------------------------------------

def test_row14_service_storm(harness):
    """Wind on/off, gusts, jerks, e-stops (service and topic), resets and commands, mixed."""
    driver = make_driver(harness, fault__frozen_time=0.0)
    rng = random.Random(14)
    counts = {}
    for i in range(STORM_CALLS):
        what = rng.choice(('enable_wind', 'estop', 'reset', 'gust', 'jerk', 'estop_topic',
                           'command'))
        if what in ('enable_wind', 'estop'):
            response = getattr(driver, f'_on_{what}')(SetBool.Request(data=rng.random() < 0.5),
                                                      SetBool.Response())
        elif what in ('reset', 'gust', 'jerk'):
            response = getattr(driver, f'_on_{what}')(Trigger.Request(), Trigger.Response())
        elif what == 'estop_topic':
            driver._on_estop_msg(Bool(data=rng.random() < 0.3))
            response = None
        else:
            driver._on_voltage_command(command([rng.uniform(-5, 5), rng.uniform(-5, 5)]))
            response = None
        if response is not None:
            assert response.message, what    # an answer always says what happened, or why not
            counts[f'{what}_ok' if response.success else f'{what}_refused'] = counts.get(
                f'{what}_ok' if response.success else f'{what}_refused', 0) + 1
        if i % 4 == 3:
            driver._on_tick()
        state = driver.core.safety.state.value
        assert state in DOCUMENTED_STATES
        u = driver.backend.u
        assert all(math.isfinite(v) and abs(v) <= U_LIMIT for v in u), u
        if state != 'ACTIVE':
            assert tuple(u) == (0.0, 0.0), (state, u)
    assert driver.core.counters['callback_errors'] == 0
    assert counts.get('estop_ok', 0) > 0 and counts.get('reset_ok', 0) > 0
    report('row 14', calls=STORM_CALLS, **dict(sorted(counts.items())),
           estops=driver.core.counters['estops'])


# --- row 13 -----------------------------------------------------------------------------

SOAK_RATE_FLOOR = 0.6      # of 1000 Hz, mean over the soak (measured 826-929 Hz under load)
LATENCY_SAMPLES = 10000    # joint_states latency from the first 10 s of the soak
STATE_TIMEOUT = 0.2        # [s] the controller's state_timeout default
SOAK_MAX_LOAD = 4.5        # 1-min load average of the soak itself (hog + 3 nodes + test)


def test_row13_soak(ros_context, ros_env, tmp_path):
    ns = ros_env.namespace
    args = bringup.parse_args(['--namespace', ns, '--out', str(tmp_path),
                               '--set', 'trms_driver:rate_hz=1000.0',
                               '--set', 'afc_controller:rate_hz=1000.0'])
    hog = subprocess.Popen([sys.executable, '-c', 'import os\nos.sched_setaffinity(0, {1})\n'
                            'while True:\n    pass\n'] if os.cpu_count() > 1 else
                           [sys.executable, '-c', 'while True:\n    pass\n'],
                           start_new_session=True)
    children = bringup.start_children(args, bringup.overrides(args), tmp_path / 'logs')
    monitor = TrmsMonitor(printer=None, context=ros_context, namespace=ns)
    executor = bringup.make_executor(ros_context)
    executor.add_node(monitor)
    diagnostics = {'trms_driver': [], 'afc_controller': []}
    latency = []
    clock = monitor.get_clock()

    def on_diag(msg):
        for s in msg.status:
            if s.hardware_id in diagnostics:
                diagnostics[s.hardware_id].append({kv.key: kv.value for kv in s.values})

    def on_js(msg):
        if len(latency) < LATENCY_SAMPLES:    # then stop: this process loads the CPU too
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            latency.append(clock.now().nanoseconds * 1e-9 - stamp)
    monitor.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    monitor.create_subscription(JointState, 'joint_states', on_js, messages.SUBSCRIPTION_QOS)

    def spin_for(seconds, until=lambda: False):
        deadline = time.monotonic() + seconds
        bringup.spin(executor, until=lambda: until() or time.monotonic() > deadline or any(
            c.poll() is not None for c in children.values()), slice_sec=0.05)

    try:
        spin_for(30.0, monitor.ready)
        assert monitor.ready(), monitor.seen
        spin_for(2.0)
        for d in diagnostics.values():
            d.clear()
        latency.clear()
        errors = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < SOAK_SECONDS:
            spin_for(1.0)
            if time.monotonic() - t0 > 5.0:
                errors.append(_tracking(monitor))
        dead = {n: c.returncode for n, c in children.items() if c.poll() is not None}
        assert not dead, dead
    finally:
        codes = bringup.stop_children(children, timeout=5.0)
        hog.kill()
        hog.wait()
        monitor.destroy_node()
    drv, ctl = diagnostics['trms_driver'], diagnostics['afc_controller']
    assert len(drv) >= 0.8 * SOAK_SECONDS and ctl
    rates = np.array([float(d['loop_rate_hz']) for d in drv])
    intervals = np.array([float(d['max_tick_interval_ms']) for d in drv])
    ages = np.array([float(d['max_command_age_ms']) for d in drv])
    last, first = drv[-1], drv[0]

    def grew(key, rows=drv):
        return int(rows[-1][key]) - int(rows[0][key])
    late, ticks, trips = grew('late_ticks'), grew('ticks'), grew('watchdog_trips')
    # A trip is the driver's own doing when its loop did not run for most of the silence; one
    # that is not is explained when the controller measured a stall of its own (it did not
    # run, so it did not publish). Likewise a stale episode of the controller.
    own_trips = grew('watchdog_trips_self_stalled')
    controller_stalls = grew('stalled_ticks', ctl)
    unexplained_trips = max(0, trips - own_trips - controller_stalls)
    stale = grew('stale_episodes', ctl)
    own_stale = grew('stale_episodes_self_stalled', ctl)
    driver_stall_windows = int(np.sum(intervals >= 0.5 * STATE_TIMEOUT * 1e3))
    unexplained_stale = max(0, stale - own_stale - driver_stall_windows)
    worst_trip_age = max(float(d['worst_trip_command_age_ms']) for d in drv)
    recoveries = grew('watchdog_recoveries')
    lat = np.array(latency) * 1e3
    figures = dict(seconds=SOAK_SECONDS, watchdog_trips=trips, own_stall_trips=own_trips,
                   controller_stalls=controller_stalls, unexplained_trips=unexplained_trips,
                   watchdog_recoveries=recoveries, worst_trip_command_age_ms=worst_trip_age,
                   stale_episodes=stale, own_stall_stale_episodes=own_stale,
                   unexplained_stale_episodes=unexplained_stale,
                   mean_rate_hz=float(rates.mean()),
                   min_window_rate_hz=float(rates.min()), late_ticks=late,
                   late_fraction=late / max(ticks, 1),
                   worst_tick_interval_ms=float(intervals.max()),
                   p50_window_worst_interval_ms=float(np.median(intervals)),
                   worst_command_age_ms=float(ages.max()),
                   joint_state_latency_p50_ms=float(np.percentile(lat, 50)),
                   joint_state_latency_p99_ms=float(np.percentile(lat, 99)),
                   joint_state_latency_max_ms=float(lat.max()),
                   joint_states_received=len(lat),
                   max_tracking_error_rad=float(max(errors)) if errors else math.nan)
    load = os.getloadavg()[0]
    figures['load_average_1min'] = load
    report('row 13', **figures)
    assert all(d['state'] == 'ACTIVE' for d in drv), [d['state'] for d in drv]
    assert int(last['faults']) == 0, last
    # The safety property, whatever the load: every trip that was not the driver's own stall
    # wrote 0 V within the timeout (plus scheduling lateness), and every trip recovered by
    # itself (the last may still be open when the final diagnostics were sent).
    assert worst_trip_age <= (TIMEOUT + LATE_MARGIN) * 1e3, figures
    assert trips - recoveries in (0, 1), figures
    if load <= SOAK_MAX_LOAD:
        assert unexplained_trips == 0, (first, last, ctl[0], ctl[-1])
        assert unexplained_stale == 0, (ctl[0], ctl[-1])
        assert rates.mean() >= SOAK_RATE_FLOOR * 1000.0, figures
    else:
        print(f'[matrix] row 13: load average {load:.1f} > {SOAK_MAX_LOAD:g}: the machine was '
              'busier than "the other core loaded"; unexplained trips / stale episodes are '
              'then the timeouts doing their job, and the loop rate is what the machine '
              'left: reported, not asserted')
    assert codes['trms_driver'] == 0, codes

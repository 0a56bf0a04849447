"""
The backend contract: what ``trms_driver`` reads angles from and writes volts to.

Pure (no rclpy). Every backend is a ``RigBackend``; ``test/test_backend_contract.py`` runs
the same tests on each:

* ``open()`` / ``close()``: idempotent; both leave the motors at 0 V. ``open`` raises
  ``BackendError`` saying exactly what is missing (library, device, card, firmware).
* ``read() -> Reading``: angles [rad] and rates [rad/s] with ``stamp`` (monotonic time of
  the sample [s]), ``seq`` (sample counter), ``stale`` (the sample is old: slow link, or the
  rig gave no new sample) and ``implausible`` (encoder fault or a jump faster than the rig
  can move).
* ``write(u_main, u_tail)``: volts, clamped to the limit, NaN -> 0 V; returns what holds
  ((0, 0) while closed or disarmed).
* ``safe_stop()``: 0 V on both motors; never raises, also when closed or unplugged.
* ``arm()``: allow ``write`` to drive the motors again after a reconnect. ``open`` arms;
  ``safe_stop`` does not disarm; a reconnect or a lost firmware session disarms, so a
  reconnect never re-arms the motors by itself: 0 V until the driver calls ``arm()``.
* ``at_rest``: False while ``write`` holds 0 V because the rig has not yet been at rest
  since its angles were zeroed (a real rig, ``rig.hardware.RestCheck``); a simulated rig
  starts at rest at its exact zero and is always True.
* ``capabilities() -> Capabilities`` and ``status() -> dict`` (``STATUS_KEYS`` counters,
  plus per-backend extras).
* Transient I/O errors (timeouts, CRC errors, truncated frames) are retried a bounded number
  of times inside the backend; then it raises ``BackendError`` and the driver goes to FAULT.
* ``advance(elapsed)``: let ``elapsed`` seconds of wall time pass: the simulation
  integrates, a real rig does nothing (returns 0).
* ``set_sensing(params)``: the sensing settings changed (a real rig uses the rate filter).

``DisturbanceInjection`` is the optional second protocol: wind, gusts, jerks and pacing,
which only a simulated rig can be told (``rig.sim_backend.SimBackend``). The real rigs are
``rig.serial_backend.SerialBackend`` (microcontroller bridge, ``docs/hardware.md``) and
``rig.comedi_backend.ComediBackend`` (Advantech PCI-1711).
``schema.driver_parameters.make_backend`` builds any of them from the driver's parameter
values.
"""

from dataclasses import dataclass
from dataclasses import field
from typing import Dict
from typing import Protocol
from typing import runtime_checkable
from typing import Tuple

BACKEND_NAMES = ('sim', 'serial', 'comedi')


class BackendError(RuntimeError):
    """The rig cannot be read or driven (after bounded retries): the driver must go to FAULT."""


@dataclass(frozen=True)
class Reading:
    """
    One sensed sample of the rig: angles [rad], rates [rad/s] and what to trust of them.

    ``stamp`` (monotonic time of the sample [s]) and ``seq`` (sample counter) do not take
    part in comparisons: two readings are equal when they report the same measurement.
    """

    pitch: float
    pitch_rate: float
    yaw: float
    yaw_rate: float
    stamp: float = field(default=0.0, compare=False)
    seq: int = field(default=0, compare=False)
    stale: bool = False
    implausible: bool = False


@dataclass(frozen=True)
class Capabilities:
    """What a backend can do; fixed while it is open."""

    u_limit: float                  # symmetric motor voltage limit [V]
    counts_per_rev: int             # encoder counts per revolution (the coarser axis)
    hardware_watchdog: bool         # the outputs drop to 0 V by themselves if the host stops
    watchdog_timeout: float = 0.0   # [s] after the last valid command; 0 = no watchdog
    supports_disturbances: bool = False
    description: str = ''           # e.g. port, firmware and protocol versions


STATUS_KEYS = ('reads', 'io_errors', 'crc_errors', 'framing_errors', 'timeouts', 'retries',
               'reconnects', 'stale_readings', 'implausible_readings', 'last_latency_s',
               'max_latency_s')
LATENCY_KEYS = ('last_latency_s', 'max_latency_s')


def empty_status() -> Dict[str, object]:
    """Return the counters every backend's ``status()`` has, all zero."""
    return {k: (0.0 if k in LATENCY_KEYS else 0) for k in STATUS_KEYS}


@runtime_checkable
class RigBackend(Protocol):
    """What every backend is (the module docstring says what each call promises)."""

    name: str
    is_open: bool
    armed: bool
    at_rest: bool

    def open(self) -> None:
        """Connect and arm, motors at 0 V."""

    def close(self) -> None:
        """0 V, then release the rig."""

    def arm(self) -> None:
        """Let writes drive the motors again."""

    def read(self) -> Reading:
        """Sample the rig."""

    def write(self, u_main: float, u_tail: float) -> Tuple[float, float]:
        """Hold these volts, clamped; return what holds."""

    def safe_stop(self) -> None:
        """0 V now; never raises."""

    def advance(self, elapsed: float) -> int:
        """Let ``elapsed`` s of wall time pass."""

    def capabilities(self) -> Capabilities:
        """Describe the rig."""

    def status(self) -> Dict[str, object]:
        """Return the counters."""

    def set_sensing(self, params) -> None:
        """Use new sensing settings."""


@runtime_checkable
class DisturbanceInjection(Protocol):
    """What only a simulated rig can be told: wind, gusts, jerks, pacing."""

    time: float                  # simulated time [s]
    wind_speed: float            # [m/s] at the rig
    wind_enabled: bool
    disturbance: Tuple[float, float]   # [N m] wind + jerk torques, pitch and yaw

    def set_wind_enabled(self, enabled: bool) -> None:
        """Switch the fan on or off (it ramps)."""

    def set_wind_params(self, params) -> None:
        """Change the wind live."""

    def add_gust(self, gust) -> None:
        """Schedule a gust (simulated time); ValueError, changing nothing, if too many wait."""

    def add_jerk(self, jerk) -> None:
        """Schedule a torque pulse (simulated time); ValueError, as ``add_gust``."""

    def set_max_catch_up(self, seconds: float) -> None:
        """Change how much simulated time one late tick may catch up [s]."""

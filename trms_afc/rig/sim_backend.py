"""
The simulated TRMS as a backend: plant, wind, jerk pulses and encoder model in real time.

``SimBackend`` keeps the backend contract (``rig.contract``) and also offers disturbance
injection (``rig.contract.DisturbanceInjection``), which only a simulation can. It runs in
real time with a ``Pacer``: every tick turns the measured elapsed wall time into whole fixed
plant steps, carrying the remainder to the next tick, so late ticks are caught up; a stall
longer than ``max_catch_up`` is not (the excess is dropped and counted) so that one long
pause cannot freeze the node in a burst of catch-up steps.
"""

from dataclasses import replace
import math
import time
from typing import Dict
from typing import Tuple

from trms_afc.physics.plant import Plant
from trms_afc.physics.plant import PlantParams
from trms_afc.physics.plant import saturate
from trms_afc.physics.sensing import Sensor
from trms_afc.physics.sensing import SensingParams
from trms_afc.physics.wind import check_room
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import jerk_torques
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import WindModel
from trms_afc.physics.wind import WindParams
from trms_afc.rig.contract import Capabilities
from trms_afc.rig.contract import empty_status
from trms_afc.rig.contract import Reading


class Pacer:
    """
    Turns measured wall time into whole plant steps of ``step`` seconds.

    The fraction of a step left over is carried to the next call; more than ``max_catch_up``
    seconds owed at once is cut to ``max_catch_up`` (a *stall*; the cut time is dropped).
    """

    def __init__(self, step: float, max_catch_up: float):
        if not (step > 0.0 and math.isfinite(step)):
            raise ValueError(f'pacer step must be > 0 s, got {step}')
        self.step = float(step)
        self.max_catch_up = float(max_catch_up)
        self.owed = 0.0
        self.steps = 0
        self.stalls = 0
        self.dropped_time = 0.0

    def steps_for(self, elapsed: float) -> int:
        """Whole steps to run for ``elapsed`` more seconds of wall time (negative -> 0)."""
        self.owed += max(0.0, elapsed)
        cap = max(self.max_catch_up, self.step)
        if self.owed > cap + self.step:
            self.stalls += 1
            self.dropped_time += self.owed - cap
            self.owed = cap
        n = int(self.owed / self.step + 1e-9)
        self.owed = max(0.0, self.owed - n * self.step)
        self.steps += n
        return n


class SimBackend:
    """The simulated TRMS: plant, wind, jerk pulses and encoder model in real time."""

    name = 'sim'
    at_rest = True   # the simulated beam starts at rest, at its exact zero

    def __init__(self, plant_params: PlantParams = None, plant_dt: float = 1e-3,
                 wind_params: WindParams = None, sensing_params: SensingParams = None,
                 seed: int = 0, max_catch_up: float = 0.1):
        self.plant = Plant(plant_params, plant_dt)
        self.wind = WindModel(wind_params, seed=seed)
        self._seed = seed
        self.sensor = Sensor(sensing_params, seed=seed)
        self.pacer = Pacer(plant_dt, max_catch_up)
        self.jerks = []
        self.u = (0.0, 0.0)
        self.disturbance = (0.0, 0.0)
        self.is_open = False
        self.armed = False
        self._reading = None
        self._read_time = 0.0
        self._sampled_at = time.monotonic()
        self._samples = 0

    @property
    def time(self) -> float:
        """Return the simulated time [s]."""
        return self.plant.t

    @property
    def u_limit(self) -> float:
        """Return the voltage saturation of both motors [V]."""
        return self.plant.params.u_limit

    @property
    def wind_speed(self) -> float:
        """Return the wind speed at the rig in the last step [m/s]."""
        return self.wind.speed

    def open(self) -> None:
        """Start with the motors at 0 V, armed, with every kernel of a tick loaded (``prime``)."""
        self.prime()
        self.u = (0.0, 0.0)
        self.is_open = True
        self.armed = True

    def prime(self) -> None:
        """
        Run once each kernel that a tick or a disturbance can reach, on a scratch rig.

        Numba loads a kernel's machine code at its first call, and compiles it there on the
        first run after a change of the sources (seconds each on this 2-core machine): here,
        before the driver's loop starts, instead of in its first ticks, where it would stall
        the loop (the driver takes a loop without ticks for STALL_LIMIT as hung and exits).
        The scratch rig has this one's parameters; its sensing is not ideal, since ideal
        sensing calls no kernel and may be switched off live.
        """
        scratch = SimBackend(self.plant.params, self.plant.dt, self.wind.params,
                             replace(self.sensor.params, ideal=False), self._seed,
                             self.pacer.max_catch_up)
        scratch.is_open = True
        scratch.write(0.5, 0.5)
        scratch.set_wind_enabled(True)
        scratch.add_gust(Gust(scratch.plant.t))
        scratch.add_jerk(Jerk(scratch.plant.t, duration=0.01))
        for _ in range(2):
            scratch.advance(scratch.plant.dt)
            scratch.read()

    def arm(self) -> None:
        """Allow writes to drive the motors (a simulation never disarms itself)."""
        self.armed = self.is_open

    def close(self) -> None:
        """Stop the motors and release the rig."""
        self.safe_stop()
        self.is_open = False

    def safe_stop(self) -> None:
        """0 V on both motors; always safe to call, also when closed."""
        self.u = (0.0, 0.0)

    def write(self, u_main: float, u_tail: float) -> Tuple[float, float]:
        """Hold ``(u_main, u_tail)`` [V], clamped to the limit (NaN -> 0); return what holds."""
        if not self.is_open:
            return self.u
        lim = self.u_limit
        self.u = (saturate(u_main, lim), saturate(u_tail, lim))
        return self.u

    def advance(self, elapsed: float) -> int:
        """Integrate through ``elapsed`` seconds of wall time; return the plant steps run."""
        n = self.pacer.steps_for(elapsed)
        for _ in range(n):
            self._step()
        if n:
            self._sampled_at = time.monotonic()
        if n and self.jerks:
            t = self.plant.t
            self.jerks = [j for j in self.jerks if j.time + j.duration > t]
        return n

    def _step(self) -> None:
        t = self.plant.t
        dt = self.plant.dt
        wp, wy = self.wind.step(t, dt)
        jp, jy = jerk_torques(self.jerks, t) if self.jerks else (0.0, 0.0)
        self.disturbance = (wp + jp, wy + jy)
        self.plant.step(self.u[0], self.u[1], self.disturbance[0], self.disturbance[1])

    def read(self) -> Reading:
        """Return the sensed sample at the current simulated time (repeated reads agree)."""
        t = self.plant.t
        if self._reading is None or t != self._read_time:
            x = self.plant.x
            dt = t - self._read_time
            self._samples += 1
            self._reading = Reading(*self.sensor.measure(x[0], x[1], x[2], x[3], dt),
                                    stamp=self._sampled_at, seq=self._samples)
            self._read_time = t
        return self._reading

    def truth(self) -> Reading:
        """Return the true (unsensed) angles and rates, for tests and logs."""
        x = self.plant.x
        return Reading(x[0], x[1], x[2], x[3])

    def capabilities(self) -> Capabilities:
        """Describe the simulated rig."""
        return Capabilities(u_limit=self.u_limit,
                            counts_per_rev=self.sensor.params.counts_per_rev,
                            hardware_watchdog=False, supports_disturbances=True,
                            description=f'simulated TRMS, plant step {self.plant.dt:g} s')

    def status(self) -> Dict[str, object]:
        """Return the counters (no I/O can fail here) and the pacing figures."""
        return dict(empty_status(), reads=self._samples, plant_steps=self.pacer.steps,
                    stalls=self.pacer.stalls, dropped_time=self.pacer.dropped_time)

    def set_sensing(self, params: SensingParams) -> None:
        """Replace the sensor model live (its rate estimators restart)."""
        self.sensor = Sensor(params, seed=self._seed)
        self._reading = None

    def set_wind_params(self, params: WindParams) -> None:
        """Change the wind live (validated by the core)."""
        self.wind.set_params(params)

    def set_max_catch_up(self, seconds: float) -> None:
        """Change how much simulated time one late tick may catch up [s]."""
        self.pacer.max_catch_up = float(seconds)

    @property
    def wind_enabled(self) -> bool:
        """Tell whether the fan is on."""
        return self.wind.enabled

    def set_wind_enabled(self, enabled: bool) -> None:
        """Switch the fan on or off now (it ramps)."""
        self.wind.set_enabled(enabled, self.plant.t)

    def add_gust(self, gust: Gust) -> None:
        """Schedule ``gust``; its ``time`` is simulated time."""
        self.wind.add_gust(gust)

    def add_jerk(self, jerk: Jerk) -> None:
        """Schedule a torque pulse (simulated ``time``); ValueError if too many are pending."""
        check_room(self.jerks, 'jerks')
        self.jerks.append(jerk)

"""
Closed-loop simulation: plant + wind + jerks + sensing + reference + controller.

The plant advances with fixed RK4 steps ``plant_dt``; the controller runs every
``control_period`` (a whole number of plant steps) on sensed data and holds its voltages in
between, as a sampled controller on the rig does.

``simulate`` runs one rig; ``simulate_batch`` runs N variants of a scenario (wind and sensor
seeds, plant parameter scalings) at once through the same loop (``_closed_loop``), one lane
per variant (``base.lanes``): the compiled kernel ``simulation.loop.run_steps`` steps the
lanes one after the other with the kernels that step one rig.
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
import math
from typing import Dict
from typing import List
from typing import Optional
from typing import Sequence

import numpy as np

from trms_afc.base.fields import ranged
from trms_afc.base.fields import same_as
from trms_afc.control import afc
from trms_afc.control import pid
from trms_afc.control.controllers import make_controller
from trms_afc.physics import plant_file
from trms_afc.physics.plant import make_params
from trms_afc.physics.plant import PITCH_RANGE
from trms_afc.physics.plant import Plant
from trms_afc.physics.plant import PlantParams
from trms_afc.physics.plant import SimulatedRig
from trms_afc.physics.plant import stack_params
from trms_afc.physics.plant import YAW_RANGE
from trms_afc.control.reference import AxisReference
from trms_afc.control.reference import ReferenceSpec
from trms_afc.control.reference import Shaping
from trms_afc.physics.sensing import Sensor
from trms_afc.physics.sensing import SensingParams
from trms_afc.physics.wind import jerk_chunk
from trms_afc.physics.wind import jerk_table
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import WindChange
from trms_afc.physics.wind import WindModel
from trms_afc.physics.wind import WindParams
from trms_afc.simulation import loop


@dataclass
class Scenario:
    """Everything one closed-loop run needs; built from a YAML file by ``scenario.load``."""

    name: str = 'scenario'
    description: str = ''
    duration: float = ranged(60.0, 1.0, 3600.0, 'simulated time [s]')
    plant_preset: str = 'paper'
    plant_file: str = ''        # a plant file (trms_identify); replaces plant_preset if set
    plant_scale: Dict[str, float] = field(default_factory=dict)
    plant_overrides: Dict[str, float] = field(default_factory=dict)
    plant_dt: float = same_as(SimulatedRig, 'plant_dt')
    u_limit: float = same_as(PlantParams, 'u_limit')
    controllers: List[str] = field(default_factory=lambda: ['afc', 'pid'])
    control_period: float = ranged(2e-3, 1e-4, 0.1,
                                   'control period, a multiple of plant_dt [s]')
    # On the rig the driver writes a command at its next tick after the sample it was
    # computed from: one control period late at least (more under load).
    command_delay: int = ranged(1, 0, 50, 'control periods from the sample a command is '
                                          'computed from to its application')
    afc_gains: afc.AfcGains = field(default_factory=afc.default_gains)
    pid_gains: pid.PidGains = field(default_factory=pid.default_gains)
    reference_pitch: ReferenceSpec = field(default_factory=ReferenceSpec)
    reference_yaw: ReferenceSpec = field(default_factory=ReferenceSpec)
    prefilter_bandwidth: float = same_as(Shaping, 'prefilter_bandwidth')
    wind: WindParams = field(default_factory=WindParams)
    wind_enabled: bool = False
    wind_on_time: float = ranged(0.0, 0.0, 3600.0, 'switch-on time of the wind [s]')
    wind_changes: List[WindChange] = field(default_factory=list)   # mean-speed schedule
    jerks: List[Jerk] = field(default_factory=list)
    sensing: SensingParams = field(default_factory=SensingParams)
    seed: int = same_as(SimulatedRig, 'seed')
    monte_carlo_variants: int = ranged(0, 0, 10000, 'Monte Carlo variants run beside the '
                                                    'nominal run (0: none)')
    monte_carlo_spread: float = ranged(0.2, 0.0, 0.9, 'Monte Carlo plant parameter spread, '
                                                      'uniform +/- this fraction')

    def gains_for(self, kind: str):
        """Return the gains of controller ``kind`` in this scenario (ValueError if unknown)."""
        known = {'afc': self.afc_gains, 'pid': self.pid_gains}
        if kind not in known:
            raise ValueError(f'unknown controller {kind!r} (known: {", ".join(known)})')
        return known[kind]


@dataclass
class RunResult:
    """Time series (sampled every control period) and metrics of one run."""

    scenario: str
    controller: str
    ideal_sensing: bool
    series: Dict[str, np.ndarray]
    metrics: Dict[str, float]


# ref_*: the reference the controller tracks (shaped where it had to be); raw_*: the raw
# reference the user asked for (``AxisReference.raw``).
PHYSICAL = ('t', 'ref_pitch', 'ref_yaw', 'raw_pitch', 'raw_yaw', 'pitch', 'yaw', 'pitch_meas',
            'yaw_meas', 'u_main', 'u_tail', 'w_pitch', 'w_yaw', 'wind_speed')
# s is the AFC's sliding variable; NaN for controllers that have none.
SERIES = PHYSICAL + ('s_pitch', 's_yaw')


RECOVERY_TOLERANCE = 0.05  # [rad] 'back at the reference' (issue 11)
RECOVERY_HOLD = 2.0        # [s] it must stay there this long to count as back
RECOVERY_GOAL = 5.0        # [s] issue 11: back within this long after an overload


@dataclass(frozen=True)
class RecoveryWatch:
    """When a run counts as back after an overload: ``window`` samples inside, from ``since``."""

    since: float               # [s] the end of the overload
    window: int                # log samples the errors must stay inside
    tolerance: float = RECOVERY_TOLERANCE
    goal: float = RECOVERY_GOAL   # [s] from ``since``: the stretch ``at_limit`` looks at

    @classmethod
    def after(cls, since: float, dt: float, hold: float = RECOVERY_HOLD,
              tolerance: float = RECOVERY_TOLERANCE) -> 'RecoveryWatch':
        """Return the watch for a log sampled every ``dt`` [s], held for ``hold`` [s]."""
        return cls(float(since), max(1, int(round(hold / dt))), float(tolerance))


def within(series: Dict[str, np.ndarray], tolerance: float) -> np.ndarray:
    """Return, per sample (and lane), whether both raw-reference errors are inside."""
    return np.maximum(np.abs(series['raw_pitch'] - series['pitch']),
                      np.abs(series['raw_yaw'] - series['yaw'])) <= tolerance


def at_limit(series: Dict[str, np.ndarray], u_limit: float, tolerance: float) -> np.ndarray:
    """
    Return, per sample (and lane), whether a motor had no authority left on its axis.

    That is: the main motor (pitch) or the tail (yaw) at its voltage limit, pushing toward
    the raw reference of its axis while that axis is more than ``tolerance`` away from it.
    Positive volts raise pitch and yaw (eqs (1), (4)).
    """
    out = np.zeros(series['u_main'].shape, dtype=bool)
    for angle, raw, u in (('pitch', 'raw_pitch', 'u_main'), ('yaw', 'raw_yaw', 'u_tail')):
        e = series[raw] - series[angle]
        v = series[u]
        out |= (np.abs(e) > tolerance) & (v * e > 0.0) & (np.abs(v) >= u_limit - 1e-9)
    return out


def fold_recovery(state: Optional[dict], t: np.ndarray, inside: np.ndarray,
                  watch: RecoveryWatch) -> dict:
    """
    Fold one stretch of a run into when it got back (``watch``), per lane.

    ``back``: seconds after ``since`` to the first sample from which the errors stay inside
    for ``window`` samples (later excursions are not held against it); ``first``: to the
    first sample inside. inf while not yet. Only samples from ``since`` on count; a run of
    inside samples may span stretches (``run``, ``start`` carry it).
    """
    lanes = inside.shape[1:]
    t = t[:, 0] if t.ndim > 1 else t      # a batch logs the same clock for every lane
    if state is None:
        state = {'run': np.zeros(lanes, dtype=np.int64), 'start': np.zeros(lanes),
                 'back': np.full(lanes, math.inf), 'first': np.full(lanes, math.inf)}
    if t.size == 0:
        return state
    shape = (-1,) + (1,) * len(lanes)
    counted = inside & (t >= watch.since).reshape(shape)
    index = np.broadcast_to(np.arange(t.size).reshape(shape), counted.shape)
    last_break = np.maximum.accumulate(np.where(counted, -1, index), axis=0)
    carried = last_break < 0
    run = index - last_break + np.where(carried, state['run'], 0)
    start = np.where(carried & (state['run'] > 0), state['start'],
                     t[np.minimum(last_break + 1, t.size - 1)])
    out = {'run': run[-1].copy(), 'start': start[-1].copy()}
    for key, window in (('back', watch.window), ('first', 1)):
        hit = run >= window
        any_hit = np.any(hit, axis=0)
        first_hit = np.argmax(hit, axis=0)
        at = np.take_along_axis(start, first_hit[None], axis=0)[0]
        new = np.where(any_hit, at - watch.since, math.inf)
        out[key] = np.where(np.isfinite(state[key]), state[key], new)
    return out


# The sums of ``accumulate`` that two stretches add (the rest: maxima, flags, last values).
_ADDED = ('n', 'n_diff', 'e1', 'e2', 'euclid', 'r1', 'r2', 'bias1', 'bias2', 'raw', 'f1', 'f2',
          'usum1', 'usum2', 'usq1', 'usq2', 'var1', 'var2', 'sat1', 'sat2')


def accumulate(sums: Optional[dict], series: Dict[str, np.ndarray], u_limit: float,
               recovery: Optional[RecoveryWatch] = None) -> dict:
    """
    Fold one stretch of a run (series along axis 0, lanes after it) into the metric sums.

    ``finish(accumulate(None, series, u_limit), dt)`` is ``metrics(series, dt, u_limit)``;
    a run logged in chunks gives the same metrics up to the order of the sums. With a
    ``recovery`` watch the sums also say when the run got back after an overload.
    """
    e1 = series['ref_pitch'] - series['pitch']
    e2 = series['ref_yaw'] - series['yaw']
    euclid = np.hypot(e1, e2)
    r1 = series['raw_pitch'] - series['pitch']
    r2 = series['raw_yaw'] - series['yaw']
    raw = np.hypot(r1, r2)
    f1 = series['raw_pitch'] - series['ref_pitch']
    f2 = series['raw_yaw'] - series['ref_yaw']
    u1 = series['u_main']
    u2 = series['u_tail']
    tol = 1e-9
    d1 = u1 if sums is None else np.concatenate((sums['last_u1'][None], u1))
    d2 = u2 if sums is None else np.concatenate((sums['last_u2'][None], u2))
    part = {
        'n': u1.shape[0], 'n_diff': d1.shape[0] - 1,
        'e1': np.sum(e1 * e1, axis=0), 'e2': np.sum(e2 * e2, axis=0),
        'euclid': np.sum(euclid * euclid, axis=0),
        'max_e1': np.max(np.abs(e1), axis=0), 'max_e2': np.max(np.abs(e2), axis=0),
        'max_euclid': np.max(euclid, axis=0),
        'r1': np.sum(r1 * r1, axis=0), 'r2': np.sum(r2 * r2, axis=0),
        'bias1': np.sum(r1, axis=0), 'bias2': np.sum(r2, axis=0),
        'raw': np.sum(raw * raw, axis=0), 'max_raw': np.max(raw, axis=0),
        'f1': np.sum(f1 * f1, axis=0), 'f2': np.sum(f2 * f2, axis=0),
        'usum1': np.sum(u1, axis=0), 'usum2': np.sum(u2, axis=0),
        'usq1': np.sum(u1 * u1, axis=0), 'usq2': np.sum(u2 * u2, axis=0),
        'var1': np.sum(np.abs(np.diff(d1, axis=0)), axis=0),
        'var2': np.sum(np.abs(np.diff(d2, axis=0)), axis=0),
        'sat1': np.count_nonzero(np.abs(u1) >= u_limit - tol, axis=0),
        'sat2': np.count_nonzero(np.abs(u2) >= u_limit - tol, axis=0),
        'max_u': np.maximum(np.max(np.abs(u1), axis=0), np.max(np.abs(u2), axis=0)),
        'finite': np.logical_and.reduce([np.all(np.isfinite(series[k]), axis=0)
                                         for k in PHYSICAL]),
        'last_u1': np.array(u1[-1]), 'last_u2': np.array(u2[-1]),
    }
    if recovery is not None:
        part['recovery'] = fold_recovery(None if sums is None else sums['recovery'],
                                         series['t'], within(series, recovery.tolerance),
                                         recovery)
        t = series['t']
        t = t[:, 0] if t.ndim > 1 else t
        watched = (t >= recovery.since) & (t < recovery.since + recovery.goal)
        shape = (-1,) + (1,) * (u1.ndim - 1)
        part['at_limit'] = np.count_nonzero(
            at_limit(series, u_limit, recovery.tolerance) & watched.reshape(shape), axis=0)
    if sums is None:
        return part
    out = dict(part)
    for key in _ADDED + (('at_limit',) if recovery is not None else ()):
        out[key] = sums[key] + part[key]
    for key in ('max_e1', 'max_e2', 'max_euclid', 'max_raw', 'max_u'):
        out[key] = np.maximum(sums[key], part[key])
    out['finite'] = sums['finite'] & part['finite']
    return out


def _value(x):
    x = np.asarray(x)
    return x.item() if x.ndim == 0 else x


def _spread(total, squares, n):
    """Return the standard deviation from a sum and a sum of squares (NaN if not finite)."""
    with np.errstate(invalid='ignore'):
        return np.sqrt(np.maximum(squares / n - (total / n) ** 2, 0.0))


def finish(sums: dict, dt: float) -> Dict[str, float]:
    """Turn the sums of ``accumulate`` into the metrics (floats, or one array entry a lane)."""
    n = sums['n']
    m = sums['n_diff']
    out = {
        # Against the raw reference: what a user sees, the headline.
        'rmse_raw': np.sqrt(sums['raw'] / n),
        'rmse_raw_pitch': np.sqrt(sums['r1'] / n),
        'rmse_raw_yaw': np.sqrt(sums['r2'] / n),
        'max_error_raw': sums['max_raw'],
        # Signed mean of the raw-reference error per axis [rad]: a steady offset (a loop
        # short of authority, or one without integral action) shows here and not in RMSE.
        'mean_error_raw_pitch': sums['bias1'] / n,
        'mean_error_raw_yaw': sums['bias2'] / n,
        # The shaped reference against the raw one: the raw-reference RMSE of a controller
        # that followed its shaped reference exactly, the same for both controllers.
        'rmse_shaping': np.sqrt((sums['f1'] + sums['f2']) / n),
        'rmse_shaping_pitch': np.sqrt(sums['f1'] / n),
        'rmse_shaping_yaw': np.sqrt(sums['f2'] / n),
        # Against the shaped reference the controller was given.
        'rmse_pitch': np.sqrt(sums['e1'] / n),
        'rmse_yaw': np.sqrt(sums['e2'] / n),
        'rmse': np.sqrt(sums['euclid'] / n),
        'max_error_pitch': sums['max_e1'],
        'max_error_yaw': sums['max_e2'],
        'max_error': sums['max_euclid'],
        'energy': (sums['usq1'] + sums['usq2']) * dt,
        # Mean |du/dt| of both motors [V/s]: how much a controller chatters on sensor noise.
        'control_variation': ((sums['var1'] / m + sums['var2'] / m) / dt if m > 0
                              else np.zeros_like(sums['var1'])),
        # Spread of each motor's command about its mean [V]: near the limit a busier
        # command is clipped more often, and each clipped peak is thrust not given.
        'command_sd_main': _spread(sums['usum1'], sums['usq1'], n),
        'command_sd_tail': _spread(sums['usum2'], sums['usq2'], n),
        'saturation_main': sums['sat1'] / n,
        'saturation_tail': sums['sat2'] / n,
        'max_abs_u': sums['max_u'],
    }
    if 'recovery' in sums:
        # After an overload: until back for the hold, and until first inside [s].
        out['recovery_s'] = sums['recovery']['back']
        out['first_return_s'] = sums['recovery']['first']
        # Of the first RECOVERY_GOAL s after it, how long a motor had nothing left (at_limit).
        out['at_limit_s'] = sums['at_limit'] * dt
    out = {k: _value(np.asarray(v, dtype=float)) for k, v in out.items()}
    out['finite'] = _value(np.asarray(sums['finite'], dtype=bool))
    return out


def metrics(series: Dict[str, np.ndarray], dt: float, u_limit: float) -> Dict[str, float]:
    """
    Tracking and effort figures of a run.

    ``rmse_raw*`` and ``max_error_raw`` are against the raw reference the user asked for
    (the headline); the other errors against the shaped reference the controller was given
    (equal for a smooth reference once its start-up blend has decayed). ``rmse_shaping*``
    is the shaped reference against the raw one: what a controller following its shaped
    reference exactly would score against the raw reference. ``rmse`` is the
    RMS of the Euclidean error sqrt(e_pitch^2 + e_yaw^2).
    With series of shape (T, N) (a batch), every metric is an array of N, one per lane.
    """
    return finish(accumulate(None, series, u_limit), dt)


@dataclass
class BatchResult:
    """Metrics (one array entry per lane) of a batch of variants of one scenario."""

    scenario: str
    controller: str
    ideal_sensing: bool
    seeds: List[int]
    plant_scales: List[Dict[str, float]]
    metrics: Dict[str, np.ndarray]
    series: Optional[Dict[str, np.ndarray]] = None   # (samples, lanes), with record=True


BATCH_CHUNK = 500   # control samples logged between two folds into the metric sums
# Plant steps x lanes of wind, jerks, noise and references computed ahead of the loop at once.
SEGMENT_LANE_STEPS = 250_000


def _sensing(sc: Scenario, ideal_sensing: Optional[bool]) -> SensingParams:
    if ideal_sensing is None:
        return sc.sensing
    return SensingParams(**{**sc.sensing.__dict__, 'ideal': bool(ideal_sensing)})


def combined_scale(base: Dict[str, float], scale: Dict[str, float]) -> Dict[str, float]:
    """Return the factors of ``base`` times those of ``scale`` (a factor left out is 1)."""
    merged = dict(base)
    for name, factor in (scale or {}).items():
        merged[name] = merged.get(name, 1.0) * float(factor)
    return merged


def scenario_plant(sc: Scenario, scale: Dict[str, float] = None):
    """Return the plant parameters of ``sc``, each scaled by ``scale`` [factor] on top."""
    merged = combined_scale(sc.plant_scale, scale)
    return make_params(sc.plant_preset, merged, dict(sc.plant_overrides, u_limit=sc.u_limit),
                       plant_file.base(sc.plant_file))


def simulate(sc: Scenario, kind: str, ideal_sensing: Optional[bool] = None,
             progress=None, recovery_since: Optional[float] = None) -> RunResult:
    """
    Run ``sc`` with controller ``kind``; ``ideal_sensing`` overrides the scenario's.

    With ``recovery_since`` [s] (an overload's end) the metrics gain ``recovery_s`` and
    ``first_return_s`` (``RecoveryWatch``).
    """
    sensing = _sensing(sc, ideal_sensing)
    series, sums = _closed_loop(sc, kind, sensing, scenario_plant(sc), sc.seed, None, True,
                                progress, recovery_since)
    dt = max(1, int(round(sc.control_period / sc.plant_dt))) * sc.plant_dt
    return RunResult(scenario=sc.name, controller=kind, ideal_sensing=sensing.ideal,
                     series=series, metrics=finish(sums, dt))


def simulate_batch(sc: Scenario, kind: str, seeds: Sequence[int],
                   plant_scales: Sequence[Dict[str, float]] = None,
                   ideal_sensing: Optional[bool] = None, record: bool = False,
                   progress=None, recovery_since: Optional[float] = None) -> BatchResult:
    """
    Run N variants of ``sc`` at once, lane i with ``seeds[i]`` and ``plant_scales[i]``.

    Lane i is the run ``simulate(replace(sc, seed=seeds[i], plant_scale=sc.plant_scale
    times plant_scales[i]), kind)``, computed by the same classes on (N,) arrays: the wind
    and sensor noise streams are those of that seed, the plant parameters those scalings,
    the reference and the gains are shared. Metrics are folded in chunks (so a long batch
    needs no (samples, N) log); ``record=True`` also returns the series, (samples, N).
    ``recovery_since`` as for ``simulate``, per lane.
    """
    seeds = [int(v) for v in seeds]
    n = len(seeds)
    if n < 1:
        raise ValueError('simulate_batch needs at least one seed')
    scales = [dict(v) for v in (plant_scales or [{}] * n)]
    if len(scales) != n:
        raise ValueError(f'{len(scales)} plant_scales for {n} seeds')
    params = stack_params([scenario_plant(sc, scale) for scale in scales])
    sensing = _sensing(sc, ideal_sensing)
    series, sums = _closed_loop(sc, kind, sensing, params, seeds, n, record, progress,
                                recovery_since)
    dt = max(1, int(round(sc.control_period / sc.plant_dt))) * sc.plant_dt
    return BatchResult(scenario=sc.name, controller=kind, ideal_sensing=sensing.ideal,
                       seeds=seeds, plant_scales=scales, metrics=finish(sums, dt),
                       series=series)


def _first_step_at(t: float, dt: float) -> int:
    """Return the first plant step k with k * dt >= t (as the loop compares them)."""
    k = max(0, int(math.ceil(t / dt)))
    while k * dt < t:
        k += 1
    while k > 0 and (k - 1) * dt >= t:
        k -= 1
    return k


def disturbance_segments(sc: Scenario, seed, n_steps: int, segment: int, lanes: int = 1):
    """
    Yield (k0, k1, disturbance) for the plant steps k0 .. k1 - 1 of ``sc``, in order.

    ``disturbance`` (3, k1 - k0, N) holds the wind speed [m/s] and the pitch and yaw
    torques [N m] (wind plus jerks) of each step for N = ``lanes`` rigs (``seed``: an int,
    or one per lane). A segment holds at most ``segment`` steps and ends where the wind
    schedule switches something. The last one ends at ``n_steps`` + 1: the loop's last tick
    is at ``n_steps``, after the last plant step. The draws do not depend on ``segment``.
    """
    wind = WindModel(sc.wind, seed=seed)
    jerks = jerk_table(sc.jerks)
    dt = sc.plant_dt
    switch_on = (_first_step_at(sc.wind_on_time, dt) if sc.wind_enabled else None)
    changes = [(_first_step_at(c.time, dt), c.mean_speed)
               for c in sorted(sc.wind_changes, key=lambda c: c.time)]
    k = 0
    while k <= n_steps:
        if switch_on is not None and k >= switch_on:
            wind.set_enabled(True, k * dt)
            switch_on = None
        while changes and k >= changes[0][0]:
            wind.set_params(replace(wind.params, mean_speed=changes.pop(0)[1]))
        end = min(n_steps + 1, k + segment, *([switch_on] if switch_on is not None else []),
                  *([changes[0][0]] if changes else []))
        steps = np.arange(k, min(end, n_steps))
        speed, w_pitch, w_yaw = wind.advance(steps * dt, dt)
        disturbance = np.empty((3, steps.shape[0], lanes))
        disturbance[0] = speed
        jerk = jerk_chunk(jerks, steps * dt)
        disturbance[1] = w_pitch + jerk[:, 0:1]
        disturbance[2] = w_yaw + jerk[:, 1:2]
        yield k, end, disturbance
        k = end


def _controller_packs(ctrl):
    """Return (kind code, AFC buffers, PID buffers) of both axes for ``loop.run_steps``."""
    n = ctrl.axes[0].lanes or 1
    packs = tuple(axis.pack for axis in ctrl.axes)
    if ctrl.kind == 'afc':
        blank = np.zeros((pid.PACK_ROWS, n))
        return loop.AFC, packs, (blank, blank)
    blank = np.zeros((afc.PACK_ROWS, n))
    return loop.PID, (blank, blank), packs


def _closed_loop(sc: Scenario, kind: str, sensing: SensingParams, params, seed, lanes,
                 record: bool, progress, recovery_since: Optional[float] = None):
    """
    Run the loop once, for one rig (``lanes`` None) or N lanes; return (series, sums).

    Plant step k is at t = k * plant_dt; at a control tick (k a multiple of ``every``) the
    controller acts on the sensed plant and its command is applied ``command_delay`` ticks
    later, held over the plant steps in between (``loop.run_steps``, compiled). The wind,
    jerks, sensor noise and references do not depend on the plant: they are computed first
    for a segment of steps (``disturbance_segments``).
    """
    plant = Plant(params, sc.plant_dt, lanes=lanes)
    sensor = Sensor(sensing, seed=seed)
    ctrl = make_controller(kind, sc.gains_for(kind), sc.u_limit, lanes=lanes)
    refs = (AxisReference(sc.reference_pitch, sc.prefilter_bandwidth, limits=PITCH_RANGE),
            AxisReference(sc.reference_yaw, sc.prefilter_bandwidth, limits=YAW_RANGE))
    n = lanes or 1
    dt = sc.plant_dt
    every = max(1, int(round(sc.control_period / dt)))
    ctrl_dt = every * dt
    watch = (None if recovery_since is None
             else RecoveryWatch.after(recovery_since, ctrl_dt))
    n_steps = int(round(sc.duration / dt))
    n_log = n_steps // every + 1
    chunk = n_log if lanes is None else min(n_log, BATCH_CHUNK)
    segment = max(1, min(n_steps // 20 + 1, SEGMENT_LANE_STEPS // n))
    log = np.empty((len(SERIES), chunk, n))
    kept = []
    sums = None
    x = plant.kernel_state()
    noisy = not sensing.ideal and sensing.noise_std > 0.0
    sense = np.array([1.0 if sensing.ideal else 0.0, sensing.noise_std, sensing.resolution])
    rates = tuple(r.values for r in sensor.rates)
    rate_tc = sensor.rates[0].time_constants
    code, afc_packs, pid_packs = _controller_packs(ctrl)
    queue = np.zeros((sc.command_delay + 1, 2, n))
    carry = np.zeros((6, n))
    finite = np.ones(n, dtype=np.bool_)
    rejected = np.zeros(2, dtype=np.int64)
    k = 0
    row = 0
    for start, end, disturbance in disturbance_segments(sc, seed, n_steps, segment, n):
        tick0 = -(-start // every)
        ticks = np.arange(tick0, -(-end // every)) * every * dt
        ref_pitch, raw_pitch = refs[0].sample_chunk(ticks, ctrl_dt)
        ref_yaw, raw_yaw = refs[1].sample_chunk(ticks, ctrl_dt)
        references = np.column_stack((ticks, ref_pitch, ref_yaw, raw_pitch, raw_yaw))
        noise = (sensor.noise.take(ticks.shape[0]) if noisy
                 else np.zeros((ticks.shape[0], 2, n)))
        while k < end:
            k, row = loop.run_steps(k, end, n_steps, every, dt, ctrl_dt, x, plant.table,
                                    start, disturbance, tick0, sense, noise, rates, rate_tc,
                                    references, code, afc_packs, pid_packs,
                                    float(sc.u_limit), queue, carry, finite, rejected, log,
                                    row)
            if row == chunk or k > n_steps:
                part = {name: (log[i, :row, 0] if lanes is None else log[i, :row]).copy()
                        for i, name in enumerate(SERIES)}
                sums = accumulate(sums, part, sc.u_limit, watch)
                if record:
                    kept.append(part)
                row = 0
        if progress is not None:
            progress(min(k, n_steps) / max(n_steps, 1))
    plant.t = n_steps * dt
    for axis, count in zip(ctrl.axes, rejected):
        axis.terms_written()
        axis.rejected_inputs += int(count)
    sums['finite'] = sums['finite'] & (finite[0] if lanes is None else finite)
    series = None
    if record:
        series = (kept[0] if len(kept) == 1 else
                  {name: np.concatenate([part[name] for part in kept]) for name in SERIES})
    return series, sums

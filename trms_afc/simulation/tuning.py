"""
Tune AFC and PID gains with one optimizer, one budget and one objective: ``trms_tune``.

Procedure (identical for both controllers, so the comparison is honest; docs/tuning.md):

1. Objective, per candidate: the mean over the training scenarios of
   ``J = rmse_raw + 0.05 * max(saturation_main, saturation_tail) + CHATTER_WEIGHT *
   control_variation`` (RMSE against the raw reference [rad]; the last term, 1e-4 rad per
   V/s of mean |du/dt|, makes a controller that turns encoder noise into +/-2.5 V chatter
   lose); a diverged candidate (``monte_carlo.diverged``: not finite, an error above 2 rad
   or a voltage past the limit) costs ``DIVERGED_COST``.
2. Optimizer: scipy's differential evolution (``scipy.optimize.differential_evolution``) on
   the logarithm of every gain inside a box per gain (``SPACE``; a ``windup_share``, when
   searched, on its own scale in [0, 1]: ``LINEAR_SPACE``). The first population is
   the shipped gains and ``popsize`` x dimensions - 1 candidates drawn around them (log-normal,
   ``INIT_SPREAD``; a uniform draw over the whole box spends the budget far from anything
   that flies). The whole generation is evaluated at once, one candidate per lane of
   ``simulate_batch`` (lanes may carry their own gains), split over the worker processes.
3. The training scenarios (``tuning_scenarios``) are disjoint from Table III, from the
   overload scenarios and from the Monte Carlo draws: other references, winds, seeds and a
   longer command delay. The result is then checked on held-out scenarios
   (``validation_scenarios``), never used for the search, with its oscillation (power of the
   error between 0.3 and 3 Hz) and saturation reported.
"""

import argparse
from dataclasses import replace
import json
import math
import multiprocessing
import sys
import time
from typing import Dict
from typing import List
from typing import Optional

import numpy as np

from trms_afc.control import afc
from trms_afc.control import pid
from trms_afc.control.reference import ReferenceSpec
from trms_afc.physics import plant_file
from trms_afc.physics.plant import PRESETS
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import WindChange
from trms_afc.physics.wind import WindParams
from trms_afc.simulation import linear
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.closed_loop import simulate_batch
from trms_afc.simulation.monte_carlo import diverged
from trms_afc.simulation.records import read_record

SPACE = {
    'afc': {'lam': (0.5, 10.0), 'gamma': (0.1, 300.0), 'sigma': (1e-4, 0.1),
            'eta': (0.01, 50.0), 'sigma_eps': (1e-3, 0.5), 'chi': (0.02, 5.0),
            'beta': (0.02, 10.0), 'e_scale': (0.05, 2.0), 'de_scale': (0.1, 10.0),
            'observer_bandwidth': (8.0, 100.0), 'e_max': (0.05, 3.0),
            'rotor_lead': (0.01, 1.5), 'rotor_lead_filter': (0.02, 0.5)},
    'pid': {'kp': (0.1, 200.0), 'ki': (0.01, 200.0), 'kd': (0.05, 200.0),
            'derivative_cutoff_hz': (0.5, 50.0)},
}
# Searched on their own scale, not the logarithm (a share of 0 is a value like any other),
# and only when asked (``--with-windup-share``, round 11 of docs/tuning.md): both controllers
# have this gain per axis, so both get the same two more dimensions.
LINEAR_SPACE = {'windup_share': (0.0, 1.0)}
# The PID's lead-lag, searched only when asked (``--with-rotor-lead``, round 12): the boxes
# of the AFC's, whose search always has it.
PID_LEAD_SPACE = {name: SPACE['afc'][name] for name in ('rotor_lead', 'rotor_lead_filter')}
LINEAR_INIT_SPREAD = 0.25   # std of the first population around the start, in the share
AXES = ('pitch', 'yaw')
CHATTER_WEIGHT = 1e-4   # [rad per V/s]
SATURATION_WEIGHT = 0.05
DIVERGED_COST = 10.0
DEFAULTS = {'afc': afc.default_gains, 'pid': pid.default_gains}
# scipy's popsize is a multiple of the dimension (AFC 26 gains x 5, PID 8 x 14 per
# generation); with these generations (plus the first population) both controllers get
# about the same budget: 2210 and 2240 evaluations. With the shares (28 and 10 gains) both
# generations hold 140 candidates, so equal generations give equal budgets.
POPSIZE = {'afc': 5, 'pid': 14}
GENERATIONS = {'afc': 16, 'pid': 19}
OSCILLATION_BAND = (0.3, 3.0)   # [Hz]
INIT_SPREAD = 0.5   # std of the first population around the start, in log units (x1.65)


def tuning_scenarios(duration: float = 25.0, with_gust: bool = False) -> List[Scenario]:
    """
    Return the scenarios gains are tuned on (none is a Table III or overload scenario).

    ``with_gust`` adds an overload of its own: a gust that drives the beam onto its stop.
    """
    gust = [Scenario(name='tune_gust_overload', duration=duration,
                     reference_pitch=ReferenceSpec('step', 0.15, 40.0, 0.0, 1.0),
                     reference_yaw=ReferenceSpec('step', -0.4, 40.0, 0.0, 1.0),
                     wind=WindParams(mean_speed=3.6, direction_deg=30.0,
                                     gusts=[Gust(duration * 0.4, 3.3, 3.5)]),
                     wind_enabled=True, seed=104)]
    return [
        Scenario(name='tune_square_wind', duration=duration,
                 reference_pitch=ReferenceSpec('square', 0.15, 16.0, 0.15, 1.0),
                 reference_yaw=ReferenceSpec('square', 0.4, 12.0, 0.0, 1.0),
                 wind=WindParams(mean_speed=3.0, direction_deg=30.0), wind_enabled=True,
                 wind_changes=[WindChange(duration * 0.6, 4.5)], seed=101),
        Scenario(name='tune_sine_triangle_wind', duration=duration,
                 reference_pitch=ReferenceSpec('sine', 0.2, 12.0, 0.1, 0.0),
                 reference_yaw=ReferenceSpec('triangle', 0.6, 18.0, 0.0, 0.0),
                 wind=WindParams(mean_speed=3.5, direction_deg=60.0), wind_enabled=True,
                 seed=102),
        Scenario(name='tune_step_late_commands', duration=duration,
                 reference_pitch=ReferenceSpec('step', 0.25, 40.0, 0.0, 1.0),
                 reference_yaw=ReferenceSpec('step', -0.5, 40.0, 0.0, 1.0),
                 wind=WindParams(mean_speed=4.2, direction_deg=20.0), wind_enabled=True,
                 command_delay=4, seed=103),
    ] + (gust if with_gust else [])


def validation_scenarios(duration: float = 40.0) -> List[Scenario]:
    """Return held-out scenarios: never used by the search, only to check its result."""
    return [
        Scenario(name='check_sine_wind', duration=duration,
                 reference_pitch=ReferenceSpec('sine', 0.25, 22.0, 0.05, 0.0),
                 reference_yaw=ReferenceSpec('sine', 0.7, 28.0, 0.0, 0.0),
                 wind=WindParams(mean_speed=4.0, direction_deg=35.0), wind_enabled=True,
                 seed=201),
        Scenario(name='check_step_wind', duration=duration,
                 reference_pitch=ReferenceSpec('square', 0.2, 25.0, 0.1, 1.0),
                 reference_yaw=ReferenceSpec('step', 0.6, 40.0, 0.0, 1.0),
                 wind=WindParams(mean_speed=3.8, direction_deg=65.0), wind_enabled=True,
                 seed=202),
    ]


def gains_to_vector(kind: str, gains, with_share: bool = False,
                    with_lead: bool = False) -> Dict[str, float]:
    """Flatten the tuned entries of ``gains`` to {'pitch.lam': value, ...} (``keys``)."""
    return {key: getattr(getattr(gains, key.split('.', 1)[0]), key.split('.', 1)[1])
            for key in keys(kind, with_share, with_lead)}


def vector_to_gains(kind: str, base, vector: Dict[str, object]):
    """Apply a flat vector (floats, or (N,) arrays for lanes) onto a copy of ``base``."""
    axes = {}
    for axis in AXES:
        changes = {k.split('.', 1)[1]: v for k, v in vector.items() if k.startswith(axis + '.')}
        axes[axis] = replace(getattr(base, axis), **changes)
    return type(base)(**axes)


def override_gains(kind: str, axes: Dict[str, Dict[str, float]], base=None):
    """
    Return the gains of controller ``kind`` with ``axes`` ({axis: {gain: value}}) set.

    Over ``base`` (default: the shipped gains). ValueError names an unknown controller,
    axis or gain, or a gain out of its range.
    """
    if kind not in DEFAULTS:
        raise ValueError(f'unknown controller {kind!r} (known: {", ".join(DEFAULTS)})')
    base = DEFAULTS[kind]() if base is None else base
    unknown = sorted(set(axes) - set(AXES))
    if unknown:
        raise ValueError(f'{kind}: unknown axis {", ".join(unknown)}')
    try:
        gains = vector_to_gains(kind, base, {f'{axis}.{name}': value
                                             for axis, named in axes.items()
                                             for name, value in named.items()})
        for axis in AXES:
            getattr(gains, axis).validate(axis)
    except (TypeError, ValueError) as err:
        raise ValueError(f'{kind}: {err}') from None
    return gains


def recorded_gains(path) -> Dict[str, object]:
    """
    Return {controller: gains} of a record (``read_record``) over the shipped gains, checked.

    ValueError names an unknown controller, axis or gain, or a gain out of its range.
    """
    out = {}
    for kind, axes in read_record(path).items():
        try:
            out[kind] = override_gains(kind, axes)
        except ValueError as err:
            raise ValueError(f'{path}: {err}') from None
    return out


def keys(kind: str, with_share: bool = False, with_lead: bool = False) -> List[str]:
    """
    Return the searched gains of ``kind`` in order ('pitch.lam', ...).

    Per axis: ``SPACE``, then the PID's lead-lag (``with_lead``, PID only), then the share.
    """
    if with_lead and kind != 'pid':
        raise ValueError('with_lead is for the PID: the AFC always searches its rotor lead')
    names = (list(SPACE[kind]) + (list(PID_LEAD_SPACE) if with_lead else [])
             + (list(LINEAR_SPACE) if with_share else []))
    return [f'{axis}.{name}' for axis in AXES for name in names]


def search_box(kind: str, names: List[str]) -> List[tuple]:
    """Return (low, high, on_log) per searched gain of ``names`` (every ``*SPACE``)."""
    boxes = {**PID_LEAD_SPACE, **SPACE[kind]}
    out = []
    for key in names:
        name = key.split('.', 1)[1]
        on_log = name not in LINEAR_SPACE
        out.append((*(boxes if on_log else LINEAR_SPACE)[name], on_log))
    return out


def lane_costs(metrics: Dict[str, np.ndarray], u_limit: float) -> np.ndarray:
    """Return J of the module docstring per lane of one scenario's batch metrics."""
    cost = (np.asarray(metrics['rmse_raw'])
            + SATURATION_WEIGHT * np.maximum(metrics['saturation_main'],
                                             metrics['saturation_tail'])
            + CHATTER_WEIGHT * np.asarray(metrics['control_variation']))
    return np.where(diverged(metrics, u_limit), DIVERGED_COST, cost)


def _evaluate_chunk(args):
    kind, base, vectors, sc = args
    gains = vector_to_gains(kind, base, {k: np.array(v) for k, v in vectors.items()})
    n = len(next(iter(vectors.values())))
    batch = simulate_batch(replace(sc, **{f'{kind}_gains': gains}), kind, [sc.seed] * n)
    return lane_costs(batch.metrics, sc.u_limit)


def evaluate(kind: str, base, candidates: np.ndarray, scenarios, pool=None,
             chunks: int = 2, names: Optional[List[str]] = None) -> np.ndarray:
    """
    Return the objective of each candidate (rows of ``candidates``: gains in ``names`` order).

    ``names`` default ``keys(kind)``. Every (chunk of candidates, scenario) pair is one batch
    job; ``pool`` maps them.
    """
    names = keys(kind) if names is None else names
    parts = np.array_split(np.arange(len(candidates)), max(1, min(chunks, len(candidates))))
    jobs = [(kind, base, {k: candidates[idx, j].tolist() for j, k in enumerate(names)}, sc)
            for idx in parts for sc in scenarios]
    results = (pool.map if pool is not None else map)(_evaluate_chunk, jobs)
    costs = np.zeros(len(candidates))
    for (idx, _), cost in zip(((idx, sc) for idx in parts for sc in scenarios), results):
        costs[idx] += cost
    return costs / len(scenarios)


def objective(kind: str, gains, scenarios) -> float:
    """Return the objective of one gain set over ``scenarios`` (as ``evaluate`` would)."""
    row = np.array([[gains_to_vector(kind, gains)[k] for k in keys(kind)]])
    return float(evaluate(kind, gains, row, scenarios)[0])


def oscillation(series, axis: str, settle: float = 5.0) -> Dict[str, float]:
    """
    Return the RMS [rad] of an axis' raw-reference error between 0.3 and 3 Hz, and its peak.

    What a sustained oscillation shows as (the tuned PID under wind sat in one near 0.6 Hz).
    """
    t = series['t']
    keep = t >= settle
    if np.count_nonzero(keep) < 2:
        return {'band_rms': math.nan, 'peak_hz': math.nan}     # a run too short to tell
    err = series[f'raw_{axis}'][keep] - series[axis][keep]
    err = err - np.mean(err)
    dt = float(t[1] - t[0])
    spectrum = np.fft.rfft(err)
    freq = np.fft.rfftfreq(err.size, dt)
    band = (freq >= OSCILLATION_BAND[0]) & (freq <= OSCILLATION_BAND[1])
    power = np.abs(spectrum) ** 2
    # Parseval: the band's share of the error's variance.
    rms = math.sqrt(2.0 * float(np.sum(power[band])) / err.size ** 2)
    peak = float(freq[band][np.argmax(power[band])]) if band.any() else math.nan
    return {'band_rms': rms, 'peak_hz': peak}


# Wind and sensor-noise seeds of the held-out spread: one seed is one gust history, and the
# held-out figures of two tunings can differ by less than one seed's luck.
VALIDATION_SEEDS = tuple(range(301, 321))


def validate(kind: str, gains, scenarios=None, seeds=VALIDATION_SEEDS) -> List[dict]:
    """
    Run ``gains`` on the held-out scenarios; return what each run measured.

    Each scenario runs with its own seed (every figure) and over ``seeds`` (``over_seeds``:
    mean, sd and max of the RMSE against the raw reference, one batch).
    """
    out = []
    for sc in scenarios or validation_scenarios():
        sc = replace(sc, **{f'{kind}_gains': gains})
        res = simulate(sc, kind)
        m = res.metrics
        entry = {'scenario': sc.name, 'rmse_raw': m['rmse_raw'],
                 'saturation_main': m['saturation_main'],
                 'saturation_tail': m['saturation_tail'],
                 'control_variation': m['control_variation'],
                 'oscillation': {axis: oscillation(res.series, axis) for axis in AXES}}
        if seeds:
            spread = np.atleast_1d(simulate_batch(sc, kind, list(seeds)).metrics['rmse_raw'])
            entry['over_seeds'] = {'seeds': len(seeds), 'mean': float(np.mean(spread)),
                                   'sd': float(np.std(spread)), 'max': float(np.max(spread))}
        out.append(entry)
    return out


def held_out_score(validation: List[dict]) -> float:
    """Return the mean over the held-out scenarios of their mean RMSE over the seeds [rad]."""
    return float(np.mean([v['over_seeds']['mean'] for v in validation]))


def validate_records(paths, seeds=VALIDATION_SEEDS, log=print) -> List[dict]:
    """
    Validate the shipped gains and those of each record (``recorded_gains``), per controller.

    Return one row per (gains, controller): its ``validate`` entries and ``held_out_score``;
    the lowest score of a controller is how a round is chosen (docs/tuning.md). A PID row
    also says how damped its linearised pitch loop is and how it holds in calm air
    (``linear.damping``, ``linear.calm_swing``).
    """
    sources = [('shipped', {kind: make() for kind, make in DEFAULTS.items()})]
    sources += [(str(path), recorded_gains(path)) for path in paths]
    rows = []
    for name, found in sources:
        for kind, gains in found.items():
            checks = validate(kind, gains, seeds=seeds)
            rows.append({'gains': name, 'controller': kind, 'validation': checks,
                         'score': held_out_score(checks)})
            if kind == 'pid':
                paper = PRESETS['paper']
                rows[-1].update(pitch_damping=linear.damping(gains.pitch, paper),
                                over_draws=linear.damping_over_draws(gains.pitch),
                                yaw_damping=linear.damping(gains.yaw, paper, axis='yaw'),
                                yaw_over_draws=linear.damping_over_draws(gains.yaw,
                                                                         axis='yaw'),
                                calm=linear.calm_swing(gains))
            log(f'[{kind}] {name}: held-out score {rows[-1]["score"]:.4f} rad')
    return rows


def validation_markdown(rows: List[dict]) -> str:
    """Render ``validate_records`` rows as a Markdown table."""
    names = [v['scenario'] for v in rows[0]['validation']] if rows else []
    lines = ['| controller | gains | ' + ' | '.join(
        f'{n}: own seed / mean +/- sd over seeds' for n in names) + ' | score | '
        'PID pitch loop: least damping (over the Monte Carlo plants: min, unstable) | '
        'PID yaw loop: the same | PID calm-air swing [rad] / decay |',
        '|---' * (len(names) + 6) + '|']
    for r in sorted(rows, key=lambda r: (r['controller'], r['score'])):
        cells = [f'{v["rmse_raw"]:.4f} / {v["over_seeds"]["mean"]:.4f} +/- '
                 f'{v["over_seeds"]["sd"]:.4f}' for v in r['validation']]
        if 'pitch_damping' in r:
            draws = r['over_draws']
            cells += [f'{r["pitch_damping"]["zeta"]:.3f} at '
                      f'{r["pitch_damping"]["frequency_hz"]:.2f} Hz ({draws["min"]:.3f}, '
                      f'{draws["unstable"]} of {draws["draws"]})',
                      f'{r["yaw_damping"]["zeta"]:.3f} at '
                      f'{r["yaw_damping"]["frequency_hz"]:.2f} Hz '
                      f'({r["yaw_over_draws"]["min"]:.3f}, {r["yaw_over_draws"]["unstable"]} of '
                      f'{r["yaw_over_draws"]["draws"]})',
                      f'{r["calm"]["swing_rad"]:.4f} / {r["calm"]["decay"]:.2f}']
        else:
            cells += ['-', '-', '-']
        lines.append(f'| {r["controller"].upper()} | {r["gains"]} | ' + ' | '.join(
            cells[:len(names)]) + f' | {r["score"]:.4f} | ' + ' | '.join(cells[len(names):])
            + ' |')
    return '\n'.join(lines) + '\n'


def on_plant(scenarios: List[Scenario], plant: str) -> List[Scenario]:
    """Return ``scenarios`` flown on the plant file ``plant`` ('' keeps their preset)."""
    return [replace(sc, plant_file=plant) for sc in scenarios] if plant else scenarios


STARTS = ('shipped', 'uniform')


DAMPED_AXES = {'pitch': ('pitch',), 'both': AXES}


# Plants the damping requirement may also hold on (``--damping-draws``): a stream of the
# Monte Carlo draws that no scenario, held-out check or Monte Carlo uses.
DAMPING_DRAW_SEED = 501


def damping_plants(params, draws: int = 0) -> list:
    """Return ``params`` and ``draws`` plants drawn around it (seed ``DAMPING_DRAW_SEED``)."""
    return [params] + (linear.drawn_plants(params, draws, DAMPING_DRAW_SEED) if draws else [])


def damping_penalty(values: np.ndarray, names: List[str], min_damping: float,
                    params, base=None, axes: str = 'both', draws: int = 0) -> np.ndarray:
    """
    Return what each candidate (rows of ``values``, PID gains ``names``) pays for damping.

    0 if each loop of ``axes`` ('both' or 'pitch'), linearised (``linear.damping``), has a
    least damping ratio of at least ``min_damping``, on ``params`` and on ``draws`` plants
    drawn around it (``damping_plants``); else 1 (more than any candidate that flies costs)
    plus 10 per unit of the largest shortfall, so the search still sees the way toward
    damped loops. ``base``: the PID gains the untuned entries come from (default: the
    shipped ones).
    """
    base = base if base is not None else DEFAULTS['pid']()
    plants = damping_plants(params, draws)
    out = np.zeros(values.shape[0])
    for i, row in enumerate(values):
        gains = vector_to_gains('pid', base, dict(zip(names, (float(v) for v in row))))
        zeta = min(linear.damping(getattr(gains, axis), plant, axis=axis)['zeta']
                   for axis in DAMPED_AXES[axes] for plant in plants)
        shortfall = min_damping - zeta
        out[i] = 1.0 + 10.0 * shortfall if shortfall > 0.0 else 0.0
    return out


def gain_values(x: np.ndarray, on_log: np.ndarray) -> np.ndarray:
    """Return the gains of search points ``x`` (last axis: the gains; ``on_log`` per gain)."""
    return np.where(on_log, np.exp(np.where(on_log, x, 0.0)), x)


def tune(kind: str, generations: Optional[int] = None, seed: int = 0, duration: float = 25.0,
         workers: int = 2, log=print, plant: str = '', start_from: str = 'shipped',
         with_gust: bool = False, base=None, min_damping: Optional[float] = None,
         damped_axes: str = 'both', damping_draws: int = 0, with_share: bool = False,
         with_lead: bool = False) -> dict:
    """
    Run the procedure of the module docstring for ``kind``; return the record.

    ``plant``: a plant file (``trms_identify``) to tune on instead of the paper preset.
    ``start_from``: 'shipped' (the first population around the start gains, ``base``) or
    'uniform' (a Latin hypercube over the whole box: a global search, which does not know
    the start gains). ``with_gust``: train on the gust overload too (``tuning_scenarios``).
    ``base``: the gains to start from and to keep the untuned entries of (default: the
    shipped ones). ``min_damping`` (PID only): the least damping ratio its linearised loops
    of ``damped_axes`` ('both' or 'pitch') must have, on the plant and on ``damping_draws``
    plants drawn around it (``damping_penalty``). ``generations``: default
    ``GENERATIONS[kind]``. ``with_share``: search each axis's ``windup_share`` too
    (``LINEAR_SPACE``); ``with_lead`` (PID only): its lead-lag too (``PID_LEAD_SPACE``).
    """
    if generations is None:
        generations = GENERATIONS[kind]
    if start_from not in STARTS:
        raise ValueError(f'start_from must be one of {STARTS}, got {start_from!r}')
    if min_damping is not None and kind != 'pid':
        raise ValueError('min_damping is for the PID only: the linear analysis '
                         '(simulation.linear) is of its loops')
    params = plant_file.read(plant) if plant else PRESETS['paper']
    from scipy.optimize import differential_evolution
    base = base if base is not None else DEFAULTS[kind]()
    names = keys(kind, with_share, with_lead)
    box = search_box(kind, names)
    on_log = np.array([lg for _, _, lg in box])
    bounds = [(math.log(lo), math.log(hi)) if lg else (lo, hi) for lo, hi, lg in box]
    # Clipped into the box before the logarithm: a start gain may be 0 (a term off).
    start_values = gains_to_vector(kind, base, with_share, with_lead)
    start = [(math.log if lg else float)(min(max(start_values[k], lo), hi))
             for k, (lo, hi, lg) in zip(names, box)]
    scenarios = on_plant(tuning_scenarios(duration, with_gust), plant)
    history = []
    per_generation = POPSIZE[kind] * len(names)
    rng = np.random.default_rng(seed)
    low, high = np.array(bounds).T
    spread = np.where(on_log, INIT_SPREAD, LINEAR_INIT_SPREAD)
    first = np.clip(np.array(start) + spread * rng.standard_normal(
        (per_generation, len(names))), low, high)
    first[0] = start
    init = first if start_from == 'shipped' else 'latinhypercube'
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context('fork')
    with ctx.Pool(max(1, workers)) as pool:
        def cost(x):
            # x: (dimensions, candidates) in log space (scipy's vectorized form).
            values = gain_values(x[None, :] if x.ndim == 1 else x.T, on_log)
            costs = evaluate(kind, base, values, scenarios, pool, chunks=workers, names=names)
            if min_damping is not None:
                costs = costs + damping_penalty(values, names, min_damping, params, base,
                                                damped_axes, damping_draws)
            history.extend(costs.tolist())
            return costs

        def progress(intermediate_result):
            # The first population is generation 0.
            log(f'[{kind}] generation {len(history) // per_generation - 1:3d}: best '
                f'{intermediate_result.fun:.4f} after {len(history)} evaluations '
                f'({time.perf_counter() - t0:.0f} s)')
        result = differential_evolution(
            cost, bounds, maxiter=generations, seed=seed, init=init,
            popsize=POPSIZE[kind],
            polish=False, tol=0.0, vectorized=True,
            updating='deferred', callback=progress)
    best = vector_to_gains(kind, base, dict(zip(names, gain_values(result.x, on_log).tolist())))
    return {'controller': kind, 'optimizer': 'scipy.optimize.differential_evolution',
            'popsize': POPSIZE[kind], 'candidates_per_generation': per_generation,
            'generations': generations, 'evaluations': len(history), 'seed': seed,
            'start_from': start_from, 'searched': names, 'min_damping': min_damping,
            'damped_axes': damped_axes if min_damping is not None else None,
            'damping_draws': damping_draws if min_damping is not None else None,
            'training': [sc.name for sc in scenarios], 'training_duration_s': duration,
            'start_gains': {axis: dict(getattr(base, axis).__dict__) for axis in AXES},
            'start_cost': objective(kind, base, scenarios),
            'cost': float(result.fun), 'wall_s': time.perf_counter() - t0,
            'plant': plant or 'paper',
            'gains': {axis: dict(getattr(best, axis).__dict__) for axis in AXES},
            'pitch_damping': (linear.damping(best.pitch, params) if kind == 'pid' else None),
            'yaw_damping': (linear.damping(best.yaw, params, axis='yaw') if kind == 'pid'
                            else None),
            'validation': validate(kind, best, on_plant(validation_scenarios(), plant))}


def main(argv=None) -> int:
    """Console entry point ``trms_tune``."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--controller', choices=['afc', 'pid', 'both'], default='both')
    parser.add_argument('--generations', type=int, default=None,
                        help='differential-evolution generations (default AFC 16, PID 19: '
                             'about 2200 evaluations per controller)')
    parser.add_argument('--duration', type=float, default=25.0,
                        help='seconds per training scenario')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--out', default='tuning.json',
                        help='the record, gains included (trms_bringup --gains flies them)')
    parser.add_argument('--start-from', choices=STARTS, default='shipped',
                        help='first population around the start gains (default: the '
                             'shipped ones, or --start-gains) or uniform over the whole box')
    parser.add_argument('--start-gains', default=None, metavar='JSON',
                        help='start from the gains of a trms_tune record instead of the '
                             'shipped ones (e.g. docs/tuning_round4.json)')
    parser.add_argument('--with-gust', action='store_true',
                        help='also train on a gust overload (tune_gust_overload)')
    parser.add_argument('--validate', nargs='*', default=None, metavar='JSON',
                        help='tune nothing: check the shipped gains and those of these '
                             'records on the held-out scenarios, over '
                             f'{len(VALIDATION_SEEDS)} seeds each')
    parser.add_argument('--damping', nargs='?', const='', default=None, metavar='JSON',
                        help='tune nothing: how damped can a PID make the pitch loop '
                             '(linear analysis, trms_afc.simulation.linear); with JSON, '
                             'also write the most damped PID there as a record')
    parser.add_argument('--min-damping', type=float, default=None, metavar='ZETA',
                        help='PID only: require this least damping ratio of its '
                             'linearised loops (see --damping)')
    parser.add_argument('--damping-draws', type=int, default=0, metavar='N',
                        help='with --min-damping: require it on N plants drawn +/-20 %% '
                             'around the plant too (a stream of their own, seed '
                             f'{DAMPING_DRAW_SEED})')
    parser.add_argument('--damped-axes', choices=sorted(DAMPED_AXES), default='both',
                        help='the loops --min-damping applies to (default both; round 6 '
                             'of docs/tuning.md used pitch)')
    parser.add_argument('--with-windup-share', action='store_true',
                        help="also search each axis's windup_share, in [0, 1] on its own "
                             'scale (round 11 of docs/tuning.md)')
    parser.add_argument('--with-rotor-lead', action='store_true',
                        help='PID only: also search its lead-lag (rotor_lead, '
                             "rotor_lead_filter per axis, in the AFC's boxes; round 12 of "
                             'docs/tuning.md)')
    parser.add_argument('--plant', default='', metavar='YAML',
                        help='tune on this plant file (trms_identify) instead of the paper '
                             'preset')
    args = parser.parse_args(argv)
    if (args.generations is not None and args.generations < 1) or args.duration <= 0.0:
        parser.error('--generations must be >= 1 and --duration > 0')
    if args.plant:
        try:
            plant_file.read(args.plant)
        except plant_file.PlantFileError as err:
            parser.error(str(err))
    if args.damping is not None:
        report = linear.damping_report(pid.default_gains(), SPACE['pid'], args.plant,
                                       seed=args.seed, afc_gains=afc.default_gains())
        print(linear.damping_markdown(report), end='')
        if args.damping:
            row = report['rows']['most_damped_pid']
            with open(args.damping, 'w') as f:
                json.dump({'pid': {'gains': {'pitch': row['gains']}, 'damping': report}},
                          f, indent=2)
            print(f'wrote {args.damping} (trms_experiments --gains flies it)')
        return 0
    if args.validate is not None:
        try:
            rows = validate_records(args.validate)
        except ValueError as err:
            parser.error(f'--validate {err}')
        print(validation_markdown(rows), end='')
        return 0
    kinds = ['afc', 'pid'] if args.controller == 'both' else [args.controller]
    if args.with_rotor_lead and kinds != ['pid']:
        parser.error('--with-rotor-lead needs --controller pid: the AFC always searches its '
                     'rotor lead')
    if args.min_damping is not None and kinds != ['pid']:
        parser.error('--min-damping needs --controller pid: it bounds the pitch loop of the PID')
    starts = {}
    if args.start_gains:
        try:
            starts = recorded_gains(args.start_gains)
        except ValueError as err:
            parser.error(f'--start-gains {err}')
    record = {}
    for kind in kinds:
        record[kind] = tune(kind, args.generations, args.seed, args.duration, args.workers,
                            plant=args.plant, start_from=args.start_from,
                            with_gust=args.with_gust, base=starts.get(kind),
                            min_damping=args.min_damping, damped_axes=args.damped_axes,
                            damping_draws=args.damping_draws,
                            with_share=args.with_windup_share,
                            with_lead=args.with_rotor_lead)
        r = record[kind]
        print(f'[{kind}] J {r["start_cost"]:.4f} -> {r["cost"]:.4f} in {r["evaluations"]} '
              f'evaluations, {r["wall_s"]:.0f} s')
        for v in r['validation']:
            osc = ', '.join(f'{a} {v["oscillation"][a]["band_rms"]:.4f} rad at '
                            f'{v["oscillation"][a]["peak_hz"]:.2f} Hz' for a in AXES)
            print(f'    held out {v["scenario"]}: rmse raw {v["rmse_raw"]:.4f}, saturation '
                  f'{v["saturation_main"]:.0%} / {v["saturation_tail"]:.0%}, oscillation {osc}; '
                  f'over {v["over_seeds"]["seeds"]} seeds {v["over_seeds"]["mean"]:.4f} +/- '
                  f'{v["over_seeds"]["sd"]:.4f}')
        print(json.dumps(r['gains'], indent=2))
    with open(args.out, 'w') as f:
        json.dump(record, f, indent=2)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""
The paper's experiments (Section IV) and any scenario file: ``trms_experiments``.

Usage::

    trms_experiments                      # the built-in paper suite (Tests 1-5, Table III)
    trms_experiments scenarios/my.yaml    # one file
    trms_experiments scenarios/           # every *.yaml in a folder
    trms_experiments --out results/ --ideal   # also run every scenario with ideal sensing
    trms_experiments --monte-carlo 100    # every scenario also over 100 variants
    trms_experiments --gains tuned.json   # fly the gains of a trms_tune record

Writes into ``--out``: ``results.json``, ``results.md`` and one PNG per scenario, plus
``table3.png`` (Fig. 16) and ``test5_euclidean.png`` (Fig. 17e) for the paper suite.

``results.json`` fields::

    {"meta": {"command", "plant_dt", "control_period", "sensing", "wall_time_s"},
     "runs": [{"scenario", "controller", "ideal_sensing", "wall_time_s",
               "metrics": {"rmse_raw", "rmse_raw_pitch", "rmse_raw_yaw", "max_error_raw"
                           (against the raw reference: the headline),
                           "mean_error_raw_pitch", "mean_error_raw_yaw" [rad] (signed
                           mean: a steady offset),
                           "rmse_shaping", "rmse_shaping_pitch", "rmse_shaping_yaw" (the
                           shaped reference against the raw one: what exact tracking of
                           the shaped reference would score),
                           "rmse_pitch", "rmse_yaw", "rmse" (RMS of the Euclidean error),
                           "max_error_pitch", "max_error_yaw", "max_error" [rad]
                           (against the shaped reference),
                           "energy" [V^2 s], "control_variation" [V/s] (mean |du/dt|,
                           both motors), "command_sd_main", "command_sd_tail" [V]
                           (spread about the mean), "saturation_main", "saturation_tail"
                           (fraction of time at the limit), "max_abs_u" [V], "finite",
                           "recovery_s" (overload scenarios; null: never back),
                           "first_return_s" (the same without the hold: the first
                           time both errors are inside), "at_limit_s" (of the first 5 s
                           after the overload, how long a motor was at its limit pushing
                           toward the reference: ``closed_loop.at_limit``)}}],
     "table3": [{"scenario", "afc_rmse_raw", "pid_rmse_raw", "ratio_raw", "afc_rmse",
                 "pid_rmse", "ratio", "shaping_rmse", "ratio_if_exact", "paper_afc",
                 "paper_pid"}],
     "monte_carlo": [{"scenario", "variants", "spread",
                      "afc": {"median", "p5", "p95", "max", "max_error_raw", "max_abs_u",
                              "diverged", "recovery" (overload scenarios: {"median",
                              "p95" [s, null: never], "within_goal", "never",
                              "at_limit_median_back", "at_limit_median_late" [s, null:
                              no such variant]})},
                      "pid": {...}, "ratio": {"median", "p5", "p95", "max"},
                      "ratio_if_exact": {...} (the AFC following its shaped reference
                      exactly, as in "table3"),
                      "afc_better_fraction", "worst": {"seed", "scale", "afc", "pid"}}]}
                      (all on rmse_raw but "recovery"; ``monte_carlo``)

The paper suite runs its Table III and overload scenarios over ``MONTE_CARLO_VARIANTS``
variants (``--monte-carlo N`` sets N for every scenario, 0 switches it off).
"""

import argparse
from dataclasses import replace
import json
import math
import multiprocessing
import os
from pathlib import Path
import sys
import time
from typing import Optional

import numpy as np

from trms_afc.base.fields import check
from trms_afc.control.reference import ReferenceSpec
from trms_afc.control.reference import Shaping
from trms_afc.simulation import monte_carlo
from trms_afc.simulation import tuning
from trms_afc.simulation.scenario import load_all
from trms_afc.physics import plant_file
from trms_afc.simulation.scenario import ScenarioError
from trms_afc.simulation.closed_loop import fold_recovery
from trms_afc.simulation.closed_loop import RECOVERY_GOAL
from trms_afc.simulation.closed_loop import RECOVERY_HOLD
from trms_afc.simulation.closed_loop import RECOVERY_TOLERANCE
from trms_afc.simulation.closed_loop import RecoveryWatch
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.closed_loop import within
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import WindChange
from trms_afc.physics.wind import WindParams

# Table III of the paper (rad, experiment).
PAPER_TABLE3 = {'test4_step_wind': (0.0823, 0.143), 'test4_sine_wind': (0.187, 0.281),
                'test4_triangle_wind': (0.105, 0.222)}
TARGET_RATIO = 0.6
MONTE_CARLO_VARIANTS = 100   # the paper suite's default (issue 11)


def paper_suite(duration: float = 60.0):
    """Return the built-in scenarios of Tests 1-5 (references chosen inside the rig's range)."""
    def ref(kind, amp, period, offset=0.0, start=1.0):
        return ReferenceSpec(kind, amp, period, offset, start)

    suite = []
    for test, kind in (('test1', 'sine'), ('test2', 'triangle'), ('test3', 'square')):
        for label, period in (('slow', 40.0), ('fast', 20.0)):
            suite.append(Scenario(
                name=f'{test}_{kind}_{label}', duration=duration,
                description=f'{kind} tracking, period {period:g} s, no wind',
                reference_pitch=ref(kind, 0.2, period, 0.1),
                reference_yaw=ref(kind, 0.6, period * 1.25), seed=11))
    wind = WindParams(mean_speed=3.8, direction_deg=45.0)
    for kind, period in (('step', 30.0), ('sine', 30.0), ('triangle', 30.0)):
        amp_p, amp_y = (0.3, 0.8) if kind == 'step' else (0.25, 0.8)
        suite.append(Scenario(
            name=f'test4_{kind}_wind', duration=duration,
            description=f'{kind} tracking under 3.8 m/s mean wind (Table III)',
            reference_pitch=ref(kind, amp_p, period, 0.0 if kind == 'step' else 0.1),
            reference_yaw=ref(kind, amp_y, period), wind=wind, wind_enabled=True, seed=21,
            monte_carlo_variants=MONTE_CARLO_VARIANTS))
    suite.extend(overload_scenarios(duration))
    suite.append(Scenario(
        name='test5_jerk', duration=duration,
        description='step references, two jerks on both rotors (Fig. 17)',
        reference_pitch=ref('step', 0.2, 30.0), reference_yaw=ref('step', 0.5, 30.0),
        jerks=[Jerk(25.0, 0.15, 0.08, 0.2), Jerk(40.0, -0.15, -0.08, 0.2)], seed=31))
    return suite


OVERLOAD_DROP = 40.0      # [s] when an overload scenario's wind falls back to 3.8 m/s


def overload_scenarios(duration: float = 60.0):
    """
    Wind beyond the rig's authority, then back to the paper's 3.8 m/s (issue 11, item 5).

    5 m/s mean at 45 and 75 degrees until ``OVERLOAD_DROP``; a 7 m/s gust peak (3.8 + 3.2)
    on the 3.8 m/s wind. Step references held inside the range: recovery is measured
    against them once the overload is over (``overload_end``).
    """
    refs = dict(reference_pitch=ReferenceSpec('step', 0.2, 30.0, 0.0, 1.0),
                reference_yaw=ReferenceSpec('step', 0.5, 30.0, 0.0, 1.0))
    out = []
    for direction in (45.0, 75.0):
        out.append(Scenario(
            name=f'overload_wind{direction:.0f}', duration=duration,
            description=(f'5 m/s mean wind at {direction:g} deg, back to 3.8 m/s at '
                         f'{OVERLOAD_DROP:g} s'),
            wind=WindParams(mean_speed=5.0, direction_deg=direction),
            wind_enabled=True, wind_changes=[WindChange(OVERLOAD_DROP, 3.8)], seed=41,
            monte_carlo_variants=MONTE_CARLO_VARIANTS, **refs))
    out.append(Scenario(
        name='overload_gust7', duration=duration,
        description='3.8 m/s wind at 45 deg with a 7 m/s gust peak at 20 s',
        wind=WindParams(mean_speed=3.8, direction_deg=45.0, gusts=[Gust(20.0, 3.2, 4.0)]),
        wind_enabled=True, seed=42, monte_carlo_variants=MONTE_CARLO_VARIANTS, **refs))
    return out


def overload_end(sc: Scenario) -> Optional[float]:
    """Return when the overload of ``sc`` is over (last wind change or gust end), or None."""
    ends = [c.time for c in sc.wind_changes]
    if sc.wind_enabled:
        ends += [g.time + 2.0 * g.length / max(sc.wind.mean_speed, 0.1) for g in sc.wind.gusts]
    return max(ends) if ends else None


def recovery_time(series, since: float, tolerance: float = RECOVERY_TOLERANCE,
                  hold: float = RECOVERY_HOLD) -> float:
    """
    Return how long [s] after ``since`` both raw-reference errors get back within ``tolerance``.

    Back means: from then on within it for ``hold`` seconds (not a passing crossing; later
    excursions of the turbulence itself are not held against it). inf if never. The runs
    compute the same on the fly (``closed_loop.fold_recovery``).
    """
    t = series['t']
    step = float(t[1] - t[0]) if t.size > 1 else 1.0
    watch = RecoveryWatch.after(since, step, hold, tolerance)
    return float(fold_recovery(None, t, within(series, tolerance), watch)['back'])


def _run(args):
    sc, kind, ideal = args
    t0 = time.perf_counter()
    if ideal == 'monte_carlo':
        variants = monte_carlo.draw_variants(sc.monte_carlo_variants, sc.monte_carlo_spread,
                                             sc.seed)
        return (monte_carlo.run_batch(sc, kind, variants, overload_end(sc)),
                time.perf_counter() - t0)
    result = simulate(sc, kind, ideal_sensing=ideal, recovery_since=overload_end(sc))
    return result, time.perf_counter() - t0


def run_all(scenarios, ideal_too: bool = False, workers: int = 2, log=print):
    """
    Run every scenario with each of its controllers; return (runs, Monte Carlo entries).

    A scenario with ``monte_carlo_variants`` > 0 also runs that many variants of itself
    for AFC and PID (``simulation.monte_carlo``); the entries keep the batch results for
    the plots (``batches``).
    """
    jobs = [(sc, kind, None) for sc in scenarios for kind in sc.controllers]
    if ideal_too:
        jobs += [(sc, kind, True) for sc in scenarios for kind in sc.controllers]
    # The long batches first, so that the two workers finish together.
    mc_jobs = [(sc, kind, 'monte_carlo') for sc in scenarios if sc.monte_carlo_variants > 0
               for kind in ('afc', 'pid')]
    results, batches = [], {}
    ctx = multiprocessing.get_context('fork')
    with ctx.Pool(max(1, workers)) as pool:
        for i, (res, wall) in enumerate(pool.imap(_run, mc_jobs + jobs), 1):
            total = len(mc_jobs) + len(jobs)
            if i <= len(mc_jobs):
                m = res.metrics['rmse_raw']
                log(f'[{i:2d}/{total}] {res.scenario:24s} {res.controller} Monte Carlo '
                    f'{len(res.seeds)} variants: rmse raw median {np.median(m):.4f}, '
                    f'max {np.max(m):.4f} rad  {wall:.1f} s')
                batches.setdefault(res.scenario, {})[res.controller] = res
                continue
            m = res.metrics
            label = ' (ideal sensing)' if res.ideal_sensing else ''
            log(f'[{i:2d}/{total}] {res.scenario:24s} {res.controller}{label:17s} '
                f'rmse raw {m["rmse_raw"]:.4f} rad (pitch {m["rmse_raw_pitch"]:.4f}, yaw '
                f'{m["rmse_raw_yaw"]:.4f})  max|u| {m["max_abs_u"]:.2f} V  {wall:.1f} s')
            results.append((res, wall))
    entries = []
    for sc in scenarios:
        if sc.name in batches:
            variants = monte_carlo.draw_variants(sc.monte_carlo_variants,
                                                 sc.monte_carlo_spread, sc.seed)
            entry = monte_carlo.summarise(sc, variants, sc.monte_carlo_spread,
                                          batches[sc.name])
            entry['batches'] = batches[sc.name]
            entries.append(entry)
    return results, entries


def table3(results, ideal: bool = False):
    """
    AFC against PID RMSE for every scenario run with both controllers.

    ``ratio_raw`` (against the raw reference) is the headline; ``ratio`` is against the
    shaped reference each controller was given. ``ratio_if_exact`` is what ``ratio_raw``
    would be if the AFC followed its shaped reference exactly (``shaping_rmse``, the
    shaping's own lag behind the raw reference, over the PID's raw RMSE): a ratio below it
    needs the AFC ahead of its shaped reference.
    """
    by = {(r.scenario, r.controller): r for r, _ in results if r.ideal_sensing == ideal}
    rows = []
    for name in dict.fromkeys(r.scenario for r, _ in results):
        if (name, 'afc') in by and (name, 'pid') in by:
            a = by[(name, 'afc')].metrics
            p = by[(name, 'pid')].metrics
            paper = PAPER_TABLE3.get(name, (None, None))
            rows.append({'scenario': name,
                         'afc_rmse_raw': a['rmse_raw'], 'pid_rmse_raw': p['rmse_raw'],
                         'ratio_raw': a['rmse_raw'] / p['rmse_raw'],
                         'afc_rmse': a['rmse'], 'pid_rmse': p['rmse'],
                         'ratio': a['rmse'] / p['rmse'],
                         'shaping_rmse': a['rmse_shaping'],
                         'ratio_if_exact': a['rmse_shaping'] / p['rmse_raw'],
                         'paper_afc': paper[0], 'paper_pid': paper[1]})
    return rows


def markdown(results, monte_carlo_entries=()) -> str:
    """Render results as Markdown: per-run metrics, AFC/PID, the Monte Carlo spread."""
    lines = ['Errors against the raw reference (what was asked for), then against the shaped '
             'reference the controller was given [rad]:', '',
             '| scenario | controller | sensing | RMSE raw | pitch raw | yaw raw | max raw | '
             'RMSE shaped | max shaped | energy [V^2 s] | sat. main | sat. tail |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r, _ in results:
        m = r.metrics
        lines.append(f'| {r.scenario} | {r.controller.upper()} | '
                     f'{"ideal" if r.ideal_sensing else "rig"} | {m["rmse_raw"]:.4f} | '
                     f'{m["rmse_raw_pitch"]:.4f} | {m["rmse_raw_yaw"]:.4f} | '
                     f'{m["max_error_raw"]:.3f} | {m["rmse"]:.4f} | {m["max_error"]:.3f} | '
                     f'{m["energy"]:.1f} | {m["saturation_main"]:.1%} | '
                     f'{m["saturation_tail"]:.1%} |')
    for ideal in (False, True):
        rows = table3(results, ideal)
        if not rows:
            continue
        lines += ['', f'AFC against PID, {"ideal" if ideal else "rig (quantised, noisy)"} '
                  f'sensing; target ratio <= {TARGET_RATIO} (shaping alone: the raw '
                  'RMSE of a controller that followed its shaped reference exactly; '
                  'exact/PID: that over the raw RMSE of the PID):', '',
                  '| scenario | AFC RMSE raw | PID RMSE raw | AFC/PID raw | target met | '
                  'AFC/PID shaped | shaping alone | exact/PID | paper AFC | paper PID | '
                  'paper AFC/PID |',
                  '|---|---|---|---|---|---|---|---|---|---|---|']
        for row in rows:
            paper = ('| | ' if row['paper_afc'] is None
                     else f'{row["paper_afc"]:.4f} | {row["paper_pid"]:.4f} | '
                          f'{row["paper_afc"] / row["paper_pid"]:.2f}')
            lines.append(f'| {row["scenario"]} | {row["afc_rmse_raw"]:.4f} | '
                         f'{row["pid_rmse_raw"]:.4f} | {row["ratio_raw"]:.2f} | '
                         f'{"yes" if row["ratio_raw"] <= TARGET_RATIO else "NO"} | '
                         f'{row["ratio"]:.2f} | {row["shaping_rmse"]:.4f} | '
                         f'{row["ratio_if_exact"]:.2f} | {paper} |')
    recoveries = [(r.scenario, r.controller, r.metrics['recovery_s'],
                   r.metrics['first_return_s'], r.metrics['at_limit_s']) for r, _ in results
                  if 'recovery_s' in r.metrics and not r.ideal_sensing]
    if recoveries:
        lines += ['', f'Recovery after an overload: seconds until both raw errors stay '
                  f'within {RECOVERY_TOLERANCE} rad for {RECOVERY_HOLD:g} s (first back: '
                  f'until they are first inside it; goal: back within {RECOVERY_GOAL:g} s; '
                  f'at limit: seconds of the first {RECOVERY_GOAL:g} s in which a motor was at '
                  'its voltage limit pushing toward the reference, with no authority left):',
                  '', '| scenario | controller | recovery [s] | goal met | first back [s] | '
                  'at limit [s] |', '|---|---|---|---|---|---|']
        lines += [f'| {name} | {kind.upper()} | {value:.2f} | '
                  f'{"yes" if value <= RECOVERY_GOAL else "NO"} | {first:.2f} | '
                  f'{limited:.2f} |'
                  for name, kind, value, first, limited in recoveries]
    if monte_carlo_entries:
        lines += ['', 'Monte Carlo (RMSE against the raw reference [rad]; wind/noise seeds and '
                  'plant parameters drawn per variant, the same for both controllers):', '',
                  monte_carlo.markdown(monte_carlo_entries).rstrip('\n')]
    return '\n'.join(lines) + '\n'


def _pyplot():
    """Return matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _finish(fig, ax, path, xlabel: str, ylabel: str) -> None:
    """Label, grid, save and close a one-axes figure."""
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    _pyplot().close(fig)


def plot_scenario(name, runs, path) -> None:
    """Paper-style figure (Figs. 6-15): references and angles, voltages and wind, errors."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    colours = {'afc': 'tab:blue', 'pid': 'tab:orange'}
    first = runs[0].series
    for ax, axis in ((axes[0, 0], 'pitch'), (axes[0, 1], 'yaw')):
        ax.plot(first['t'], first[f'raw_{axis}'], 'k-', lw=0.8, alpha=0.6, label='raw reference')
        if not np.array_equal(first[f'raw_{axis}'], first[f'ref_{axis}']):
            ax.plot(first['t'], first[f'ref_{axis}'], 'k--', lw=1, label='shaped')
    for r in runs:
        s = r.series
        c = colours.get(r.controller)
        lab = r.controller.upper()
        axes[0, 0].plot(s['t'], s['pitch'], color=c, lw=1, label=lab)
        axes[0, 1].plot(s['t'], s['yaw'], color=c, lw=1, label=lab)
        axes[1, 0].plot(s['t'], s['u_main'], color=c, lw=0.6, label=lab)
        axes[1, 1].plot(s['t'], s['u_tail'], color=c, lw=0.6, label=lab)
        axes[2, 0].plot(s['t'], s['raw_pitch'] - s['pitch'], color=c, lw=1, label=lab)
        axes[2, 1].plot(s['t'], s['raw_yaw'] - s['yaw'], color=c, lw=1, label=lab)
    titles = (('pitch [rad]', 'yaw [rad]'), ('u main [V]', 'u tail [V]'),
              ('pitch error (raw ref.) [rad]', 'yaw error (raw ref.) [rad]'))
    for row, pair in zip(axes, titles):
        for ax, title in zip(row, pair):
            ax.set_ylabel(title)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc='upper right')
    for ax in axes[-1]:
        ax.set_xlabel('time [s]')
    if np.any(first['wind_speed'] > 0.0):     # what the beam felt, beside the main motor
        wind_ax = axes[1, 0].twinx()
        wind_ax.plot(first['t'], first['wind_speed'], color='0.5', lw=0.6)
        wind_ax.set_ylabel('wind [m/s] (grey)')
    fig.suptitle(name)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_table3(rows, path) -> None:
    """Fig. 16: RMSE histogram of AFC and PID per scenario."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r['afc_rmse_raw'] for r in rows], 0.4, label='AFC')
    ax.bar(x + 0.2, [r['pid_rmse_raw'] for r in rows], 0.4, label='PID')
    ax.set_xticks(x, [r['scenario'] for r in rows], rotation=20, fontsize=8)
    _finish(fig, ax, path, '', 'RMSE of Euclidean error, raw reference [rad]')


def plot_euclidean(runs, path) -> None:
    """Fig. 17(e): Euclidean error over time for each controller."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for r in runs:
        s = r.series
        ax.plot(s['t'], np.hypot(s['raw_pitch'] - s['pitch'], s['raw_yaw'] - s['yaw']),
                lw=1, label=r.controller.upper())
    _finish(fig, ax, path, 'time [s]', 'Euclidean error [rad]')


def json_safe(value):
    """Return ``value`` with every non-finite float as None (strict JSON has no inf/NaN)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_outputs(results, out: Path, command: str, wall: float,
                  monte_carlo_entries=()) -> dict:
    """Write results.json, results.md and the figures; return the JSON document."""
    out.mkdir(parents=True, exist_ok=True)
    entries = [{k: v for k, v in e.items() if k != 'batches'} for e in monte_carlo_entries]
    doc = {
        'meta': {'command': command, 'wall_time_s': wall},
        'runs': [{'scenario': r.scenario, 'controller': r.controller,
                  'ideal_sensing': r.ideal_sensing, 'wall_time_s': w, 'metrics': r.metrics}
                 for r, w in results],
        'table3': table3(results),
        'table3_ideal_sensing': table3(results, ideal=True),
        'monte_carlo': entries,
    }
    (out / 'results.json').write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False))
    (out / 'results.md').write_text(markdown(results, entries))
    for entry in monte_carlo_entries:
        monte_carlo.plot(entry, entry['batches'], out / f'monte_carlo_{entry["scenario"]}.png')
    names = dict.fromkeys(r.scenario for r, _ in results)
    for name in names:
        runs = [r for r, _ in results if r.scenario == name and not r.ideal_sensing]
        if runs:
            plot_scenario(name, runs, out / f'{name}.png')
    rows = [row for row in doc['table3'] if row['scenario'] in PAPER_TABLE3]
    if rows:
        plot_table3(rows, out / 'table3.png')
    jerk_runs = [r for r, _ in results if r.scenario == 'test5_jerk' and not r.ideal_sensing]
    if jerk_runs:
        plot_euclidean(jerk_runs, out / 'test5_euclidean.png')
    return doc


def gain_settings(items) -> dict:
    """
    Parse ``--set`` items ``CONTROLLER.AXIS.GAIN=VALUE`` into {controller: {axis: {gain: V}}}.

    ValueError names the item that is not of that form or whose value is not a number
    (names and ranges are checked by ``tuning.override_gains``).
    """
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        parts = name.strip().split('.')
        try:
            if not sep or len(parts) != 3 or not all(parts):
                raise ValueError
            number = float(value)
        except ValueError:
            raise ValueError(f'--set {item!r}: expected CONTROLLER.AXIS.GAIN=VALUE with a '
                             'number, e.g. afc.yaw.gamma=10') from None
        kind, axis, gain = parts
        out.setdefault(kind, {}).setdefault(axis, {})[gain] = number
    return out


def main(argv=None) -> int:
    """Console entry point ``trms_experiments``."""
    parser = argparse.ArgumentParser(description='Run TRMS scenarios (default: the paper '
                                     'suite) and write results.json, results.md and figures.')
    parser.add_argument('paths', nargs='*', help='scenario files or folders')
    parser.add_argument('--out', default='results', help='output folder (default results/)')
    parser.add_argument('--ideal', action='store_true',
                        help='also run every scenario with ideal sensing (labelled)')
    parser.add_argument('--duration', type=float, default=None,
                        help='override every scenario duration [s]')
    parser.add_argument('--workers', type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument('--monte-carlo', type=int, default=None, metavar='N',
                        help='run every scenario also over N variants (wind/noise seeds, '
                             'plant +/- spread); 0: none. Default: each scenario sets it '
                             f'({MONTE_CARLO_VARIANTS} in the paper suite for the Table III '
                             'and overload scenarios)')
    parser.add_argument('--scenario', action='append', default=None, metavar='NAME',
                        help='run only the scenario(s) of this name (repeatable)')
    parser.add_argument('--prefilter-bandwidth', type=float, default=None, metavar='W',
                        help='shape every step, square and triangle with this bandwidth '
                             f"[rad/s] instead of the scenario's (default "
                             f'{Shaping.prefilter_bandwidth:g}), for both controllers')
    parser.add_argument('--gains', action='append', default=None, metavar='JSON',
                        help='fly the gains of a trms_tune record (its --out) instead of the '
                             'shipped ones, for the controllers it holds (repeatable: one '
                             'record per controller)')
    parser.add_argument('--set', action='append', default=None, metavar='CTRL.AXIS.GAIN=V',
                        dest='gain_settings',
                        help='fly one gain changed, over the shipped gains or those of '
                             '--gains and the scenario files (repeatable), e.g. '
                             'afc.yaw.gamma=10')
    parser.add_argument('--plant', default=None, metavar='YAML',
                        help='fly every scenario on this plant file (trms_identify) instead '
                             'of its preset; the Monte Carlo then spreads around it')
    args = parser.parse_args(argv)
    if args.monte_carlo is not None and args.monte_carlo < 0:
        parser.error(f'--monte-carlo must be >= 0, got {args.monte_carlo}')
    if args.prefilter_bandwidth is not None:
        try:
            check(Shaping(prefilter_bandwidth=args.prefilter_bandwidth), 'reference')
        except ValueError as err:
            parser.error(f'--prefilter-bandwidth: {err}')
    try:
        if args.paths:
            scenarios = [sc for p in args.paths for sc in load_all(p)]
        else:
            scenarios = paper_suite()
            args.ideal = True  # the paper suite always reports ideal sensing beside
        if args.plant is not None:
            plant_file.read(args.plant)      # a bad file fails before anything runs
            scenarios = [replace(sc, plant_file=args.plant) for sc in scenarios]
        if args.gains is not None:
            recorded = {}
            for path in args.gains:
                for kind, gains in tuning.recorded_gains(path).items():
                    if kind in recorded:
                        raise ValueError(f'{path}: {kind} gains given by two --gains records')
                    recorded[kind] = gains
            scenarios = [replace(sc, **{f'{kind}_gains': g for kind, g in recorded.items()})
                         for sc in scenarios]
        if args.gain_settings is not None:
            settings = gain_settings(args.gain_settings)
            scenarios = [replace(sc, **{f'{kind}_gains': tuning.override_gains(
                kind, axes, sc.gains_for(kind)) for kind, axes in settings.items()})
                for sc in scenarios]
    except (ScenarioError, plant_file.PlantFileError, ValueError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    if args.scenario:
        known = [sc.name for sc in scenarios]
        unknown = sorted(set(args.scenario) - set(known))
        if unknown:
            parser.error(f'--scenario: no scenario named {", ".join(unknown)}; '
                         f'choose among {", ".join(known)}')
        scenarios = [sc for sc in scenarios if sc.name in args.scenario]
    if args.prefilter_bandwidth is not None:
        scenarios = [replace(sc, prefilter_bandwidth=args.prefilter_bandwidth)
                     for sc in scenarios]
    if args.duration is not None:
        scenarios = [replace(sc, duration=args.duration) for sc in scenarios]
    if args.monte_carlo is not None:
        scenarios = [replace(sc, monte_carlo_variants=args.monte_carlo) for sc in scenarios]
    n_mc = sum(1 for sc in scenarios if sc.monte_carlo_variants > 0)
    print(f'running {len(scenarios)} scenario(s) on {args.workers} worker(s)'
          + (f', {n_mc} of them also as a Monte Carlo' if n_mc else ''), flush=True)
    t0 = time.perf_counter()
    results, entries = run_all(scenarios, ideal_too=args.ideal, workers=args.workers)
    wall = time.perf_counter() - t0
    out = Path(args.out)
    write_outputs(results, out, ' '.join(['trms_experiments'] + (argv or sys.argv[1:])), wall,
                  entries)
    print()
    print(markdown(results, entries))
    print(f'wrote {out}/results.json, {out}/results.md and figures in {wall:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())

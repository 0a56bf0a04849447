"""
Monte Carlo over wind/noise seeds and plant uncertainty, through the batch path (issue 11).

Each scenario runs as N variants: lane i has its own turbulence and sensor-noise seed and its
own plant, every parameter of ``physics.plant.UNCERTAIN`` scaled by a factor drawn uniformly
in [1 - spread, 1 + spread]. The draws depend only on the scenario's seed, N and the spread
(``draw_variants``), so both controllers meet the same N rigs, and they come from a stream of
their own (``STREAM``), not from those of the tuning scenarios. Figures are on ``rmse_raw``
(against the raw reference).
"""

from dataclasses import dataclass
from dataclasses import replace
import math
from typing import Dict
from typing import List
from typing import Optional
from typing import Sequence

import numpy as np

from trms_afc.physics.plant import UNCERTAIN
from trms_afc.simulation.closed_loop import BatchResult
from trms_afc.simulation.closed_loop import combined_scale
from trms_afc.simulation.closed_loop import RECOVERY_GOAL
from trms_afc.simulation.closed_loop import RECOVERY_HOLD
from trms_afc.simulation.closed_loop import RECOVERY_TOLERANCE
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate_batch

STREAM = 0x4D43          # 'MC': the Monte Carlo draws' own random stream
DEFAULT_SPREAD = 0.2     # +/- 20 % (issue 11)
# A lane whose angle error ever exceeds this [rad] (the beam driven far from the reference,
# onto a stop), or that saw a non-finite state or command, counts as diverged.
DIVERGED_ERROR = 2.0


@dataclass
class Variants:
    """The N rigs of one Monte Carlo: a seed and a plant scaling per lane."""

    seeds: List[int]
    scales: List[Dict[str, float]]


def draw_variants(n: int, spread: float = DEFAULT_SPREAD, seed: int = 0) -> Variants:
    """Return ``n`` variants drawn from the Monte Carlo stream for scenario seed ``seed``."""
    if n < 1:
        raise ValueError(f'a Monte Carlo needs at least 1 variant, got {n}')
    if not (0.0 <= spread < 1.0):
        raise ValueError(f'Monte Carlo spread must be in [0, 1), got {spread}')
    rng = np.random.default_rng([STREAM, int(seed)])
    seeds = [int(v) for v in rng.integers(1, 2 ** 31 - 1, size=n)]
    factors = rng.uniform(1.0 - spread, 1.0 + spread, size=(n, len(UNCERTAIN)))
    scales = [{name: float(f) for name, f in zip(UNCERTAIN, row)} for row in factors]
    return Variants(seeds, scales)


def variant_scenario(sc: Scenario, variants: Variants, i: int) -> Scenario:
    """Return variant ``i`` of ``sc`` as a scenario of its own: lane i of ``run_batch``."""
    return replace(sc, seed=variants.seeds[i],
                   plant_scale=combined_scale(sc.plant_scale, variants.scales[i]),
                   monte_carlo_variants=0)


def run_batch(sc: Scenario, kind: str, variants: Variants,
              recovery_since: Optional[float] = None) -> BatchResult:
    """Run controller ``kind`` on every variant of ``sc`` at once (``simulate_batch``)."""
    return simulate_batch(sc, kind, variants.seeds, variants.scales,
                          recovery_since=recovery_since)


def _finite_or_inf(values) -> np.ndarray:
    """Return the values with NaN lanes as inf: the worst possible, not a hole in the stats."""
    values = np.atleast_1d(np.asarray(values, dtype=float))
    return np.where(np.isfinite(values), values, np.inf)


def _stats(values: np.ndarray) -> Dict[str, float]:
    return {'median': float(np.median(values)), 'p5': float(np.percentile(values, 5)),
            'p95': float(np.percentile(values, 95)), 'max': float(np.max(values))}


def diverged(metrics: Dict[str, np.ndarray], u_limit: float) -> np.ndarray:
    """Per lane: not finite, an error past ``DIVERGED_ERROR``, or a voltage past the limit."""
    return (~np.asarray(metrics['finite'], dtype=bool)
            | ~(np.asarray(metrics['max_error_raw']) <= DIVERGED_ERROR)
            | ~(np.asarray(metrics['max_abs_u']) <= u_limit + 1e-9))


def summarise(sc: Scenario, variants: Variants, spread: float,
              results: Dict[str, BatchResult]) -> dict:
    """
    Return the ``results.json`` entry of one scenario's Monte Carlo (AFC against PID).

    ``worst`` is the variant where the AFC does worst against the PID (highest ratio).
    ``ratio_if_exact``: the ratio each variant would have if the AFC followed its shaped
    reference exactly (``rmse_shaping`` over the PID's raw RMSE, as in Table III).
    """
    afc = _finite_or_inf(results['afc'].metrics['rmse_raw'])
    pid = _finite_or_inf(results['pid'].metrics['rmse_raw'])
    ratio = afc / pid
    worst = int(np.argmax(np.where(np.isnan(ratio), np.inf, ratio)))
    entry = {
        'scenario': sc.name, 'variants': len(variants.seeds), 'spread': spread,
        'afc': _stats(afc), 'pid': _stats(pid), 'ratio': _stats(ratio),
        'ratio_if_exact': _stats(_finite_or_inf(results['afc'].metrics['rmse_shaping']) / pid),
        'afc_better_fraction': float(np.mean(afc < pid)),
        'worst': {'seed': variants.seeds[worst], 'scale': variants.scales[worst],
                  'afc': float(afc[worst]), 'pid': float(pid[worst])},
    }
    for kind, res in results.items():
        m = res.metrics
        entry[kind].update(
            max_error_raw=float(np.max(m['max_error_raw'])),
            max_abs_u=float(np.max(m['max_abs_u'])),
            diverged=int(np.count_nonzero(diverged(m, sc.u_limit))))
        if 'recovery_s' in m:
            entry[kind]['recovery'] = recovery_stats(m['recovery_s'], m['at_limit_s'])
    return entry


def recovery_stats(recovery_s, at_limit_s) -> Dict[str, float]:
    """
    Return the spread of the variants' recovery times [s] after an overload (inf: never).

    Quantiles are taken as sample values (``inverted_cdf``), so a p95 of never stays inf.
    ``at_limit_s`` (the metric of each variant) tells why a variant is late: the median of
    it over the variants back within the goal and over those that are not (NaN if none).
    """
    values = _finite_or_inf(recovery_s)
    limited = np.atleast_1d(np.asarray(at_limit_s, dtype=float))
    late = values > RECOVERY_GOAL

    def median(mask):
        return float(np.median(limited[mask])) if np.any(mask) else math.nan

    return {'median': float(np.quantile(values, 0.5, method='inverted_cdf')),
            'p95': float(np.quantile(values, 0.95, method='inverted_cdf')),
            'within_goal': float(np.mean(~late)),
            'never': int(np.count_nonzero(np.isinf(values))),
            'at_limit_median_back': median(~late), 'at_limit_median_late': median(late)}


def plot(entry: dict, results: Dict[str, BatchResult], path) -> None:
    """Distribution plot: RMSE of each controller per variant, and the AFC/PID ratio."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    afc = np.atleast_1d(results['afc'].metrics['rmse_raw'])
    pid = np.atleast_1d(results['pid'].metrics['rmse_raw'])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    top = float(max(np.max(afc), np.max(pid))) * 1.05
    ax1.scatter(pid, afc, s=10, alpha=0.7)
    ax1.plot([0.0, top], [0.0, top], 'k--', lw=0.8, label='AFC = PID')
    ax1.set_xlabel('PID RMSE, raw reference [rad]')
    ax1.set_ylabel('AFC RMSE, raw reference [rad]')
    ax1.legend()
    ax1.grid(alpha=0.3)
    ratio = afc / pid
    ax2.hist(ratio, bins=max(5, int(math.sqrt(ratio.size)) * 2))
    r = entry['ratio']
    for value, style, label in ((r['median'], '-', 'median'), (r['p95'], ':', 'p95')):
        ax2.axvline(value, color='k', ls=style, lw=1, label=f'{label} {value:.2f}')
    ax2.axvline(1.0, color='tab:red', lw=1, label='AFC = PID')
    ax2.set_xlabel('AFC/PID RMSE ratio')
    ax2.set_ylabel('variants')
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(f'{entry["scenario"]}: {entry["variants"]} variants, seeds and plant '
                 f'+/-{entry["spread"]:.0%}; AFC better in {entry["afc_better_fraction"]:.0%}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _seconds(value: float) -> str:
    return '-' if math.isnan(value) else f'{value:.2f}'


def markdown(entries: Sequence[dict]) -> str:
    """Render the Monte Carlo entries as a Markdown table."""
    lines = ['| scenario | variants | AFC median / p95 | PID median / p95 | ratio median | '
             'ratio p5 / p95 / max | AFC better | diverged AFC / PID | exact/PID median / '
             'p95 |',
             '|---|---|---|---|---|---|---|---|---|']
    for e in entries:
        a, p, r = e['afc'], e['pid'], e['ratio']
        lines.append(f'| {e["scenario"]} | {e["variants"]} | {a["median"]:.4f} / '
                     f'{a["p95"]:.4f} | {p["median"]:.4f} / {p["p95"]:.4f} | '
                     f'{r["median"]:.2f} | {r["p5"]:.2f} / {r["p95"]:.2f} / {r["max"]:.2f} | '
                     f'{e["afc_better_fraction"]:.0%} | {a["diverged"]} / {p["diverged"]} | '
                     f'{e["ratio_if_exact"]["median"]:.2f} / {e["ratio_if_exact"]["p95"]:.2f} |')
    recovering = [e for e in entries if 'recovery' in e['afc']]
    if recovering:
        lines += ['', f'Recovery after the overload over the variants: seconds until both raw '
                  f'errors stay within {RECOVERY_TOLERANCE} rad for {RECOVERY_HOLD:g} s '
                  f'(goal: within {RECOVERY_GOAL:g} s):', '',
                  '| scenario | variants | AFC median / p95 [s] | AFC within goal | AFC never | '
                  'AFC at limit, back / late [s] | PID median / p95 [s] | PID within goal | '
                  'PID never | PID at limit, back / late [s] |',
                  '|---|---|---|---|---|---|---|---|---|---|']
        for e in recovering:
            cells = []
            for kind in ('afc', 'pid'):
                r = e[kind]['recovery']
                cells.append(f'{r["median"]:.2f} / {r["p95"]:.2f} | {r["within_goal"]:.0%} | '
                             f'{r["never"]} | {_seconds(r["at_limit_median_back"])} / '
                             f'{_seconds(r["at_limit_median_late"])}')
            lines.append(f'| {e["scenario"]} | {e["variants"]} | {cells[0]} | {cells[1]} |')
        lines += ['', f'At limit: median seconds, of the first {RECOVERY_GOAL:g} s after the '
                  'overload, in which a motor was at its voltage limit pushing toward a raw '
                  f'reference its axis was more than {RECOVERY_TOLERANCE} rad away from (no '
                  'authority left), over the variants back within the goal and over the late '
                  'ones.']
    return '\n'.join(lines) + '\n'

"""The paper suite's metrics, held to what the interpreted core gave before the kernels."""

from dataclasses import replace
import json
import math
from pathlib import Path

import numpy as np
import pytest

from trms_afc.control.afc import AfcAxisGains
from trms_afc.control.afc import AfcGains
from trms_afc.control.pid import PidAxisGains
from trms_afc.control.pid import PidGains
from trms_afc.simulation import experiments
from trms_afc.simulation import monte_carlo
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.closed_loop import simulate_batch

REFERENCE = json.loads((Path(__file__).parent / 'data' / 'paper_suite_reference.json')
                       .read_text())
# Compiled kernels do the same IEEE operations in the same order; what may differ is the
# last bit of a libm call against numpy's (sin, tanh, exp), amplified over a 60 s run.
RELATIVE = 1e-9
# The gains the reference was made with (round 4 of docs/tuning.md), not the shipped ones:
# this test holds the arithmetic to the interpreted core, whatever gains are tuned later.
GAINS = dict(
    afc_gains=AfcGains(**{axis: AfcAxisGains(**g)
                          for axis, g in REFERENCE['gains']['afc'].items()}),
    pid_gains=PidGains(**{axis: PidAxisGains(**g)
                          for axis, g in REFERENCE['gains']['pid'].items()}))
SUITE = {sc.name: replace(sc, **GAINS) for sc in experiments.paper_suite()}

pytestmark = pytest.mark.slow


def _differences(got, want):
    """Return {metric: relative difference} of two metric dicts (lists for a batch)."""
    out = {}
    for key, ref in want.items():
        a = np.asarray(got[key], dtype=float)
        b = np.asarray(ref, dtype=float)
        scale = np.maximum(np.abs(b), 1e-12)
        out[key] = float(np.max(np.abs(a - b) / scale))
    return out


@pytest.mark.parametrize('run', sorted(REFERENCE['runs']))
def test_every_run_of_the_suite_keeps_its_metrics(run):
    name, kind = run.split('/')
    got = simulate(SUITE[name], kind).metrics
    diff = _differences(got, REFERENCE['runs'][run])
    worst = max(diff, key=diff.get)
    assert diff[worst] <= RELATIVE, (run, worst, got[worst], REFERENCE['runs'][run][worst])
    assert all(math.isfinite(v) for v in diff.values())


@pytest.mark.parametrize('kind', ['afc', 'pid'])
def test_a_monte_carlo_batch_keeps_its_metrics(kind):
    sc = SUITE['test4_step_wind']
    n = len(REFERENCE['batch'][kind]['rmse_raw'])
    variants = monte_carlo.draw_variants(n, sc.monte_carlo_spread, sc.seed)
    got = simulate_batch(sc, kind, variants.seeds, variants.scales).metrics
    diff = _differences(got, REFERENCE['batch'][kind])
    worst = max(diff, key=diff.get)
    assert diff[worst] <= RELATIVE, (kind, worst)


def report() -> None:
    """Print, per run, rmse_raw before the kernels and now, and the worst relative change."""
    print(f'{"run":34s} {"rmse_raw before":>16s} {"now":>16s}  worst relative change')
    worst_all = 0.0
    for run in sorted(REFERENCE['runs']):
        name, kind = run.split('/')
        got = simulate(SUITE[name], kind).metrics
        diff = _differences(got, REFERENCE['runs'][run])
        worst = max(diff, key=diff.get)
        worst_all = max(worst_all, diff[worst])
        print(f'{run:34s} {REFERENCE["runs"][run]["rmse_raw"]:16.12f} {got["rmse_raw"]:16.12f}'
              f'  {diff[worst]:.1e} ({worst})')
    print(f'largest relative change over every metric of every run: {worst_all:.1e} '
          f'(tolerance {RELATIVE:g})')


if __name__ == '__main__':
    report()   # python test/test_paper_suite_parity.py

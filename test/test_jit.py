"""
The compiled kernels and the same source interpreted (``TRMS_JIT=0``) give identical results.

One code path, two ways to run it: numba compiles the kernels of ``trms_afc.base.jit``, and
with ``TRMS_JIT=0`` Python runs the very same functions. A subprocess runs the interpreted
path (the choice is made at import); this process the compiled one; every logged series and
every metric must be equal, bit for bit.
"""

from dataclasses import replace
import inspect
import os
from pathlib import Path

import numpy as np
import pytest

from trms_afc.base import jit
from trms_afc.physics.wind import Jerk
from trms_afc.simulation import closed_loop
from trms_afc.simulation import experiments

HERE = Path(__file__).resolve().parent
SCALES = [{}, {'I1': 1.15, 'kc': 0.85, 'B1phi': 1.2}, {'a1': 0.8, 'T11': 1.2}]


def cases():
    """Return {name: {series or metric name: array}} of runs reaching every kernel."""
    sc = next(s for s in experiments.paper_suite(2.0) if s.name == 'test4_step_wind')
    # The wind from the start and a jerk, so that every term moves within two seconds.
    sc = replace(sc, duration=2.0, monte_carlo_variants=0, jerks=[Jerk(0.5, 0.15, 0.08, 0.2)],
                 reference_pitch=replace(sc.reference_pitch, start=0.2),
                 reference_yaw=replace(sc.reference_yaw, start=0.2))
    out = {}
    for kind in sc.controllers:
        for ideal in (False, True):
            run = closed_loop.simulate(sc, kind, ideal_sensing=ideal)
            out[f'{kind}_{ideal}'] = {**run.series, **{f'metric_{k}': v for k, v
                                                       in run.metrics.items()}}
        batch = closed_loop.simulate_batch(sc, kind, seeds=[3, 4, 5], plant_scales=SCALES,
                                           record=True)
        out[f'{kind}_batch'] = {**batch.series, **{f'metric_{k}': v for k, v
                                                   in batch.metrics.items()}}
    return out


def write_cases(path: str) -> None:
    """Write ``cases()`` to ``path`` (.npz), keys 'case/name'."""
    flat = {f'{case}/{name}': np.asarray(v) for case, values in cases().items()
            for name, v in values.items()}
    np.savez(path, **flat)


def test_the_kernels_compile_here():
    assert jit.ENABLED and jit.numba is not None, 'numba is a dependency: the kernels compile'
    assert 'numba' in jit.describe()


def test_loaded_counts_the_signatures_a_kernel_has_machine_code_for():
    @jit.kernel
    def twice(x):
        return 2.0 * x

    try:
        name = twice.py_func.__qualname__
        assert jit.loaded()[name] == 0
        twice(1.0)
        twice(np.ones(2))
        assert jit.loaded()[name] == 2
    finally:
        jit.KERNELS.remove(twice)


def test_gained_names_the_kernels_with_more_signatures_than_before():
    assert jit.gained({'a': 1, 'b': 0}, {'a': 1, 'b': 2, 'c': 1}) == ['b', 'c']
    assert jit.gained(jit.loaded()) == []


def test_compiled_and_interpreted_kernels_agree_bit_for_bit(tmp_path, fresh_python):
    out = tmp_path / 'interpreted.npz'
    env = dict(os.environ, TRMS_JIT='0')
    code = (f'import sys; sys.path.insert(0, {str(HERE)!r}); import test_jit; '
            f'test_jit.write_cases({str(out)!r}); print(test_jit.jit.describe())')
    stdout = fresh_python(code, env)
    assert 'interpreted' in stdout, stdout
    interpreted = np.load(out)
    compiled = cases()
    compared = 0
    for case, values in compiled.items():
        for name, value in values.items():
            other = interpreted[f'{case}/{name}']
            assert other.shape == np.shape(value), (case, name)
            assert np.array_equal(other, np.asarray(value), equal_nan=True), (
                case, name, np.nanmax(np.abs(np.asarray(other, float) - np.asarray(value, float))))
            compared += 1
    assert compared == len(interpreted.files)
    # The runs moved: a run that stayed at rest would agree trivially.
    assert np.max(np.abs(compiled['afc_False']['pitch'])) > 0.05
    assert np.max(np.abs(compiled['pid_batch']['yaw'])) > 0.05


def test_a_node_process_loads_its_kernels_without_scipy_linalg(fresh_python):
    # jit hides scipy.linalg from numba's BLAS probe (a sixth of a warm node's start); a
    # kernel then still runs, and scipy.linalg still imports when asked for.
    code = ('import sys; from trms_afc.control.controllers import make_controller; '
            'c = make_controller("afc"); c.step(0.01, 0.01, (0.1, 0, 0), (0.1, 0, 0), 2e-3); '
            'print("scipy.linalg" in sys.modules); import scipy.linalg; '
            'print(scipy.linalg.solve([[2.0]], [4.0])[0])')
    assert fresh_python(code, timeout=120).split() == ['False', '2.0']


@pytest.mark.skipif(not jit.ENABLED, reason='TRMS_JIT=0: numba is not imported')
def test_numba_loads_without_coverage_unless_coverage_runs(fresh_python):
    # jit hides coverage while numba imports (a tenth of a warm node's start): a node process
    # never imports it, and numba still reports compiled lines when coverage was there first.
    # Not under a coverage run of these tests: coverage would start in the child too.
    env = {k: v for k, v in os.environ.items() if not k.startswith(('COVERAGE_', 'COV_CORE_'))}
    done = []
    for first in ('', 'import coverage; '):
        code = (first + 'import sys; from trms_afc.base import jit; '
                'from numba.misc import coverage_support as c; '
                'print("coverage" in sys.modules, c.coverage_available)')
        done.append(fresh_python(code, env, timeout=120).split())
    assert done == [['False', 'False'], ['True', 'True']]


def test_no_kernel_calls_what_the_blas_probe_chooses_for():
    # Without the probe numba multiplies np.correlate and np.convolve by a loop, not by BLAS:
    # a kernel calling them would compute differently in each process (jit.import_hiding).
    from trms_afc.tools import warm_up  # noqa: F401 (imports every module with kernels)
    sources = {k.__name__: inspect.getsource(getattr(k, 'py_func', k)) for k in jit.KERNELS}
    assert len(sources) > 20
    for name, source in sources.items():
        for call in ('correlate', 'convolve'):
            assert call not in source, f'kernel {name} calls np.{call}'

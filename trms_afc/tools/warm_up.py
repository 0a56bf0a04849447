"""
Compile every kernel once, so that the first node or run after an install starts warm.

``python -m trms_afc.tools.warm_up`` (``scripts/setup_venv.sh`` runs it) flies a tenth of a
second of Test 4 under wind with each controller, for one rig and for two lanes, with the
encoder model and with ideal sensing, and takes one derivative of the plant; then it steps,
as the nodes and tools do, each controller (both axes at once and one axis), the plant,
the sensor, the observer, the wind and the open-loop integration, for one rig and for two
lanes.
That reaches every kernel (``jit.KERNELS``; a test checks). The machine code lands in the
cache of ``trms_afc.base.jit`` and later processes load it. Without numba (``TRMS_JIT=0``)
it only checks that the kernels run.
"""

import argparse
from dataclasses import replace
import sys
import time

import numpy as np

from trms_afc.base import jit
from trms_afc.control.controllers import make_controller
from trms_afc.control.observer import AccelerationObserver
from trms_afc.physics import plant
from trms_afc.physics import sensing
from trms_afc.physics import wind
from trms_afc.simulation import closed_loop
from trms_afc.simulation import experiments


def warm_up(duration: float = 0.1) -> float:
    """Run every kernel once; return the seconds it took."""
    t0 = time.perf_counter()
    sc = next(s for s in experiments.paper_suite(duration) if s.name == 'test4_step_wind')
    sc = replace(sc, duration=duration, monte_carlo_variants=0)
    for kind in sc.controllers:
        for ideal in (False, True):
            closed_loop.simulate(sc, kind, ideal_sensing=ideal)
            closed_loop.simulate_batch(sc, kind, seeds=[1, 2], ideal_sensing=ideal)
    p = plant.make_params('paper')
    plant.derivatives(0.0, np.zeros(plant.N_STATES), (1.0, 0.5), (0.0, 0.0), p)
    plant.integrate(np.zeros(plant.N_STATES), np.zeros((2, 3)), np.zeros((2, 3)), p, 1e-3)
    sensing.quantise(np.zeros(2), sensing.SensingParams().resolution)
    for lanes in (None, 2):
        angle = 0.01 if lanes is None else np.full(lanes, 0.01)
        ref = (0.1, 0.0, 0.0)
        for kind in sc.controllers:
            ctrl = make_controller(kind, lanes=lanes)
            ctrl.step(angle, angle, ref, ref, 2e-3)
            ctrl.axes[0].step(angle, ref, 2e-3)
        plant.Plant(p, lanes=lanes).step(1.0, 0.5)
        sensor = sensing.Sensor(seed=1 if lanes is None else list(range(lanes)))
        sensor.measure(angle, 0.0, angle, 0.0, 2e-3)
        sensor.measure(angle, 0.0, angle, 0.0, 2e-3)
        observer = AccelerationObserver(lanes=lanes)
        observer.update(angle, 2e-3)
        observer.update(angle, 2e-3)
        wind.WindModel(seed=1 if lanes is None else list(range(lanes))).step(0.0, 1e-3)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    """Entry point: ``python -m trms_afc.tools.warm_up``."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    parser.parse_args(argv)
    seconds = warm_up()
    print(f'[warm_up] kernels ready in {seconds:.1f} s ({jit.describe()})', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""warm_up: every kernel runs once, and the command says where its machine code went."""

import os

import pytest

from trms_afc.base import jit
from trms_afc.tools import warm_up


def test_warm_up_runs_every_kernel_and_says_where_the_cache_is(capsys):
    assert warm_up.main([]) == 0
    line = capsys.readouterr().out
    assert line.startswith('[warm_up] kernels ready in ')
    assert jit.describe() in line


# Run in a fresh process on an empty cache: a kernel only called from other kernels is
# compiled with its caller, and one that is loaded from a warm cache compiles nothing.
_CHECK = """
import importlib
import pkgutil
import trms_afc
from trms_afc.base import jit
from trms_afc.tools import warm_up
for module in pkgutil.walk_packages(trms_afc.__path__, 'trms_afc.'):
    if not module.name.startswith(('trms_afc.nodes', 'trms_afc.ros')):
        importlib.import_module(module.name)
warm_up.warm_up()
print(len(jit.KERNELS))
print(' '.join(name for name, signatures in jit.loaded().items() if not signatures))
"""


@pytest.mark.skipif(not jit.ENABLED, reason='TRMS_JIT=0: nothing is compiled')
def test_warm_up_compiles_every_kernel_of_the_package(tmp_path, fresh_python):
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    env.pop('NUMBA_CACHE_DIR', None)
    out = fresh_python(_CHECK, env).splitlines()
    assert int(out[0]) > 40
    assert out[1:] == [''] or out[1:] == [], f'kernels warm_up never reached: {out[1:]}'

"""
Compiled kernels: ``@kernel`` is numba's ``njit`` with an on-disk cache, or nothing.

One code path: a kernel is plain Python on floats and numpy arrays, compiled by numba
(``nopython``, ``cache=True``, ``nogil``; numpy's error model, so 1/0 is inf as in numpy, not
an exception). ``TRMS_JIT=0`` in the environment runs the very same source interpreted (slow;
``test_jit.py`` holds the two to identical results). Numba needs no build step (colcon and
``pip install -e .`` stay as they are) and a kernel stays readable Python.

The cache. Numba keys a kernel's cache on its own file only, so a change in a kernel it
calls from another file would be missed: the cache directory is named after a hash of all
the package's sources instead, ``~/.cache/trms_afc/numba/<hash>`` (or under
``$XDG_CACHE_HOME``; ``$TMPDIR/trms_afc_numba_<uid>`` if that is not writable). The first
run after an install compiles (``scripts/setup_venv.sh`` does it, through
``trms_afc.tools.warm_up``); later processes load the machine code in milliseconds.
"""

import hashlib
import importlib
import os
from pathlib import Path
import shutil
import sys
import tempfile
from types import ModuleType
from typing import Dict
from typing import List
from typing import Sequence

ENABLED = os.environ.get('TRMS_JIT', '1') != '0'
PACKAGE = Path(__file__).resolve().parents[1]
KEEP_OLD = 3        # cache directories of earlier sources kept beside the current one


def sources_hash() -> str:
    """Return a short hash of every .py file of the package (names and contents)."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.rglob('*.py')):
        digest.update(str(path.relative_to(PACKAGE)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / '.probe'
        probe.write_text('')
        probe.unlink()
        return True
    except OSError:
        return False


def _prune(root: Path, current: str) -> None:
    """Remove all but the newest ``KEEP_OLD`` cache directories of other sources."""
    try:
        old = sorted((d for d in root.iterdir() if d.is_dir() and d.name != current),
                     key=lambda d: d.stat().st_mtime, reverse=True)
    except OSError:
        return
    for stale in old[KEEP_OLD:]:
        shutil.rmtree(stale, ignore_errors=True)


def cache_dir() -> Path:
    """Return (and create) the cache directory of the current sources."""
    current = sources_hash()
    home = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    root = Path(home) / 'trms_afc' / 'numba'
    if not _writable(root / current):
        root = Path(tempfile.gettempdir()) / f'trms_afc_numba_{os.getuid()}'
        _writable(root / current)
    _prune(root, current)
    return root / current


# Every kernel made so far, in the order of definition (``warm_up`` checks it reached them).
KERNELS = []


def import_hiding(module: str, hidden: Sequence[str]) -> ModuleType:
    """
    Import ``module`` while the modules named in ``hidden`` cannot be imported.

    A name already imported is left alone (hiding it then saves nothing). The hidden names
    import normally again afterwards.
    """
    hide = [name for name in hidden if name not in sys.modules]
    for name in hide:
        sys.modules[name] = None     # an import of it raises ImportError
    try:
        return importlib.import_module(module)
    finally:
        for name in hide:
            del sys.modules[name]


if ENABLED:
    # Numba reads its cache location once, at import: set it first, unless the user did.
    os.environ.setdefault('NUMBA_CACHE_DIR', str(cache_dir()))
    # numba imports coverage (0.06-0.12 s of a warm node's start here; colcon-core brings
    # it, through pytest-cov) only to report compiled lines when coverage runs: coverage is
    # then imported already, and is not hidden.
    numba = import_hiding('numba', ('coverage',))
    # numba.np.arraymath looks for BLAS by importing scipy.linalg (0.15-0.18 s of a warm
    # start), only to choose how np.correlate and np.convolve multiply, which no kernel
    # calls (test_jit checks). np.dot and np.linalg look for BLAS when they compile.
    import_hiding('numba.np.arraymath', ('scipy.linalg',))

    def kernel(function):
        """Compile ``function`` with numba (cached on disk); the same source either way."""
        compiled = numba.njit(cache=True, nogil=True, error_model='numpy')(function)
        KERNELS.append(compiled)
        return compiled
else:
    numba = None

    def kernel(function):
        """Return ``function`` as it is: ``TRMS_JIT=0`` runs the kernels interpreted."""
        KERNELS.append(function)
        return function


def loaded() -> Dict[str, int]:
    """Return, by qualified name, for how many signatures each kernel has machine code."""
    return {getattr(k, 'py_func', k).__qualname__: len(k.signatures) if ENABLED else 1
            for k in KERNELS}


def gained(before: Dict[str, int], after: Dict[str, int] = None) -> List[str]:
    """Return the kernels with machine code for more signatures ``after`` (now) than ``before``."""
    after = loaded() if after is None else after
    return sorted(name for name, count in after.items() if count > before.get(name, 0))


def describe() -> str:
    """Say how kernels run here, for logs and benchmark reports."""
    if not ENABLED:
        return 'interpreted (TRMS_JIT=0)'
    return f'numba {numba.__version__}, cache {os.environ["NUMBA_CACHE_DIR"]}'

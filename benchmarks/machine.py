"""Describe the machine a benchmark ran on: CPU, cores, load, Python and library versions."""

import os
from pathlib import Path
import platform
import subprocess
import sys
from typing import Dict
from typing import Optional

REPO = Path(__file__).resolve().parent.parent


def cpu_model() -> str:
    """Return the CPU model name from /proc/cpuinfo (or platform.processor())."""
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as f:
            for line in f:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def load_average() -> list:
    """Return the 1, 5 and 15 minute load averages (empty where unknown)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def versions() -> Dict[str, str]:
    """Return the versions of the libraries the benchmarks compare or run on."""
    out = {'python': platform.python_version()}
    for name, module in (('numpy', 'numpy'), ('scipy', 'scipy'), ('control', 'control'),
                         ('simple-pid', 'simple_pid'), ('rclpy', 'rclpy')):
        try:
            mod = __import__(module)
            out[name] = getattr(mod, '__version__', None) or _dist_version(name)
        except Exception:  # noqa: B902 - a missing or broken library is reported, not fatal
            out[name] = 'not installed'
    return out


def _dist_version(name: str) -> str:
    from importlib import metadata
    for dist in ('ros-jazzy-' + name, name):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return 'unknown'


def source_revision() -> Optional[Dict[str, object]]:
    """
    Return the commit the benchmarks ran from and whether its tree had local changes.

    None outside a git checkout (an installed copy): a README figure can then not be tied
    to a commit, and the report says so.
    """
    def git(*args):
        return subprocess.run(('git', '-C', str(REPO)) + args, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    try:
        commit = git('rev-parse', '--short', 'HEAD')
        modified = bool(git('status', '--porcelain', '--untracked-files=no'))
    except (OSError, subprocess.SubprocessError):
        return None
    return {'commit': commit, 'modified': modified}


def describe() -> Dict[str, object]:
    """Return the machine description stored in results.json."""
    return {
        'cpu_model': cpu_model(),
        'logical_cores': os.cpu_count(),
        'usable_cores': len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity')
        else os.cpu_count(),
        'platform': platform.platform(),
        'python_implementation': platform.python_implementation(),
        'executable': sys.executable,
        'versions': versions(),
        'load_average': load_average(),
    }

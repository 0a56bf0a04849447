"""
Compare two ``results.json`` of ``trms_experiments`` value by value.

``python scripts/compare_results.py A/results.json B/results.json`` prints every value that
differs (wall times and the command line excepted: they are not results) and exits 1 if
any does, 0 if the two runs agree to the last digit.
"""

import json
import sys

NOT_RESULTS = ('wall_time_s', 'command')


def flatten(data, path: str = '') -> dict:
    """Return {'/runs[0]/metrics/rmse': value, ...} of every leaf of ``data``."""
    if isinstance(data, dict):
        items = ((f'{path}/{key}', value) for key, value in data.items())
    elif isinstance(data, list):
        items = ((f'{path}[{i}]', value) for i, value in enumerate(data))
    else:
        return {path: data}
    out = {}
    for sub_path, value in items:
        out.update(flatten(value, sub_path))
    return out


def differences(a: dict, b: dict) -> list:
    """Return (path, value in a, value in b) of every result that differs."""
    fa, fb = flatten(a), flatten(b)
    return [(path, fa.get(path), fb.get(path)) for path in sorted(set(fa) | set(fb))
            if path.rsplit('/', 1)[-1] not in NOT_RESULTS and fa.get(path) != fb.get(path)]


def main(argv=None) -> int:
    """Print the differences of two results files; exit 1 if there are any."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__.strip())
        return 2
    a, b = (json.loads(open(path).read()) for path in argv)
    found = differences(a, b)
    for path, left, right in found:
        print(f'{path}: {left!r} -> {right!r}')
    compared = sum(1 for path in flatten(a) if path.rsplit('/', 1)[-1] not in NOT_RESULTS)
    print(f'{compared} values compared, {len(found)} differ')
    return 1 if found else 0


if __name__ == '__main__':
    sys.exit(main())

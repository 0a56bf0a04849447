"""
``trms_plot``: paper-style figures and the RMSE per axis of a recorded run.

Usage::

    trms_plot out/bag                  # a rosbag2 folder (MCAP or sqlite3), or a .mcap file
    trms_plot out/csv                  # a CSV folder of trms_recorder / trms_bringup --csv
    trms_plot out/trms_run.csv         # the sampled series trms_bringup writes
    trms_plot out/bag -o run.png --csv run.csv --u-limit 2.5
    trms_plot --live [--namespace rig2] [-o live.png]   # watch a running rig (``live``)

Draws reference against angle for pitch and yaw, both voltages, both tracking errors and
the wind speed (``run_report.plot_run``) and prints the RMSE per axis (``run_report.report``:
the same report ``trms_bringup`` prints at the end of a run, which calls ``plot_recording``
on its own bag). The figure goes to ``-o`` (default: the input's name with ``.png``, next to
it). A recording is sampled at every joint state from the start of the run
(``recording.series``); ``--whole`` plots from its first joint state instead.
"""

import argparse
from pathlib import Path
import sys
from typing import Callable
from typing import Dict
from typing import Optional

from rosbags.rosbag2 import ReaderError

from trms_afc.physics.plant import U_LIMIT
from trms_afc.ros import recording
from trms_afc.tools import run_report
from trms_afc.tools.live import run_live

READ_ERRORS = (ReaderError, ValueError, KeyError, OSError)   # what an unreadable input raises


def default_png(path: Path) -> Path:
    """Return where the figure of ``path`` goes by default: ``<path>.png`` beside it."""
    path = Path(path)
    if path.suffix in ('.csv', '.mcap'):
        return path.with_suffix('.png')
    return path.parent / (path.name + '.png')


def plot_recording(path: Path, png: Optional[Path] = None, csv: Optional[Path] = None,
                   u_limit: Optional[float] = None, title: str = '', kind: str = '',
                   namespace: Optional[str] = None, whole: bool = False,
                   log: Callable[[str], None] = print) -> Optional[Dict[str, float]]:
    """
    Read a recording (or a series CSV), then ``run_report.report`` it; return the metrics.

    ``u_limit`` defaults to the one stored with the recording, else the driver's default;
    ``kind`` to the controller named on its ``diagnostics``.
    """
    path = Path(path)
    png = Path(png) if png is not None else default_png(path)
    if png.suffix != '.png':
        png = png.with_name(png.name + '.png')
    stored = None
    if run_report.is_series_csv(path):
        series = run_report.read_csv(path)
    else:
        rec = recording.load(path, namespace)
        series = recording.series(rec, use_run_start=not whole)
        kind = kind or recording.controller_kind(rec)
        stored = recording.u_limit(rec)
    if u_limit is None:
        u_limit = stored if stored is not None else U_LIMIT
    return run_report.report(series, png, u_limit, title=title or f'{path.name} ({kind or "?"})',
                             csv=csv, kind=kind, log=log)


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line."""
    p = argparse.ArgumentParser(prog='trms_plot', description=__doc__.split('\n')[1])
    p.add_argument('path', type=Path, metavar='BAG_OR_CSV', nargs='?',
                   help='rosbag2 folder, .mcap file, CSV folder or series CSV file')
    p.add_argument('--live', action='store_true',
                   help='watch the running rig instead: a window, or the PNG of -o '
                        '(default trms_live.png without a display), redrawn live')
    p.add_argument('--window', type=float, default=30.0, metavar='S',
                   help='--live: seconds shown (default 30)')
    p.add_argument('--refresh-hz', type=float, default=2.0, metavar='HZ',
                   help='--live: redraws per second (default 2)')
    p.add_argument('--duration', type=float, default=0.0, metavar='S',
                   help='--live: stop after this long (default: at Ctrl-C)')
    p.add_argument('-o', '--output', type=Path, metavar='PNG',
                   help='figure to write (default: BAG_OR_CSV with .png, beside it)')
    p.add_argument('--csv', type=Path, metavar='FILE', help='also write the sampled series')
    p.add_argument('--u-limit', type=float, metavar='V',
                   help='voltage limit for the saturation figures (default: the one stored '
                        'with the recording, else the driver default)')
    p.add_argument('--title', default='', help='figure title')
    p.add_argument('--controller', default='', metavar='KIND',
                   help='label of the run (default: the controller on diagnostics)')
    p.add_argument('--namespace', metavar='NS',
                   help='the rig to plot when a bag holds several (e.g. /rig2)')
    p.add_argument('--whole', action='store_true',
                   help='from the first joint state, not from the start of the run')
    return p.parse_args(argv)


def main(argv=None) -> int:
    """Entry point of ``trms_plot``: 0 if a figure was written, 1 if nothing to score."""
    args = parse_args(argv)
    if args.live:
        if args.path is not None:
            print('trms_plot: --live watches the running rig; it takes no BAG_OR_CSV',
                  file=sys.stderr)
            return 2
        if args.window <= 0.0 or args.refresh_hz <= 0.0:
            print('trms_plot: --window and --refresh-hz must be > 0', file=sys.stderr)
            return 2
        ns = args.namespace or ''
        stats = run_live(args.output, '/' + ns.strip('/') if ns else '', args.window,
                         args.refresh_hz, args.duration)
        print(f'trms_plot --live: {stats["frames"]} redraws')
        return 0
    if args.path is None:
        print('trms_plot: give BAG_OR_CSV, or --live', file=sys.stderr)
        return 2
    if not args.path.exists():
        print(f'trms_plot: {args.path} does not exist', file=sys.stderr)
        return 2
    try:
        m = plot_recording(args.path, args.output, args.csv, args.u_limit, args.title,
                           args.controller, args.namespace, args.whole)
    except READ_ERRORS as err:
        print(f'trms_plot: cannot read {args.path}: {err}', file=sys.stderr)
        return 2
    return 0 if m is not None else 1


if __name__ == '__main__':
    sys.exit(main())

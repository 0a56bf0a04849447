"""
The records ``trms_tune`` writes, read back (no simulation imported: the launcher reads them).

A record is ``{controller: {"gains": {axis: {gain: value}}, ...}}``, one controller or both.
"""

import json
from pathlib import Path
from typing import Dict


def read_record(path) -> Dict[str, Dict[str, Dict[str, float]]]:
    """
    Return the gains of a ``trms_tune`` record: {controller: {axis: {gain: value}}}.

    A record may hold one controller or both, and some gains only. ValueError naming the
    file and what is wrong if it is not such a record.
    """
    try:
        record = json.loads(Path(path).read_text())
        return {kind: {axis: {name: float(value) for name, value in gains.items()}
                       for axis, gains in entry['gains'].items()}
                for kind, entry in record.items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise ValueError(f'{path}: not a trms_tune record ({type(err).__name__}: '
                         f'{err})') from None

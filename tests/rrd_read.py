"""Read a .rrd back with rerun's own reader (rerun.experimental.RrdReader): rows per entity on its timelines,
and the static entities' components as numpy arrays."""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np


def rrd_contents(path: Path) -> tuple[Counter, dict[str, dict[str, np.ndarray]]]:
    """(entity path -> rows logged on timelines, static entity path -> {component: values})."""
    import rerun.experimental as rre

    rows: Counter = Counter()
    static: dict[str, dict[str, np.ndarray]] = {}
    for chunk in rre.RrdReader(str(path)).stream():
        if chunk.is_static:
            batch = chunk.to_record_batch()
            comps = {}
            for name, col in zip(batch.schema.names, batch.columns):
                comps[name] = np.array(col.to_pylist()[-1])
            static[chunk.entity_path] = comps
        else:
            rows[chunk.entity_path] += chunk.num_rows
    return rows, static

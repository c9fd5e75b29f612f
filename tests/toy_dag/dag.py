from pipeline.stage import Dag
from pipeline.store import write_store

from .finish import finish
from .load import load
from .scale import scale
from .smooth import smooth
from .stats import stats


def publish(path, entries, task_level, attrs):
    eps = {e: ({"z": es["finish"]["z_centred"]}, {"length": int(es["finish"]["z_centred"].shape[0])})
           for e, es in entries.items()}
    write_store(path, eps, {**attrs, "mean": float(task_level["stats"]["mean"][0])})


def build() -> Dag:
    return Dag(stages=[load, scale, smooth, stats, finish], publish=publish)


def build_sidecar() -> Dag:
    """load -> scale -> offset (reads the sidecar ``bias``)."""
    from .offset import offset

    def publish_offset(path, entries, task_level, attrs):
        write_store(path, {e: ({"y": es["offset"]["y"]}, {}) for e, es in entries.items()}, attrs)

    return Dag(stages=[load, scale, offset], publish=publish_offset)

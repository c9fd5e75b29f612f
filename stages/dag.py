"""The EgoZero DAG. Stages after ``ingest`` (hand fusion, correspondence, tracking, epipolar filter,
triangulation, episode, MAD outliers, augmentation) land with their own issue; until then the DAG
ends at ``ingest`` and publishes no training store."""
from __future__ import annotations

from pipeline.stage import Dag

from .ingest import discover, ingest


def build() -> Dag:
    return Dag(stages=[ingest], publish=None, discover=discover)

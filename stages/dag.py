"""The EgoZero DAG: an Aria recording -> object points and hand actions in the first camera frame.

    ingest -> hand_fusion -> actions ----------------------------.
                `-> mps_prior (fan-in) ------------------------------+
       `----> correspondence -> tracking -> epipolar_filter -> triangulate -> shapes (fan-in) -> pinch (fan-in)
                                                   -> episode -> outliers (fan-in) -> augment -> quality
The publish step writes ``datasets/<task>/dataset.zarr`` and ``datasets/<task>/report/`` (stages.report).
"""
from __future__ import annotations

from pipeline.stage import Dag

from .actions import actions
from .augment import augment
from .correspondence import correspondence
from .epipolar_filter import epipolar_filter
from .episode import episode
from .hand_fusion import hand_fusion
from .ingest import discover, ingest
from .mps_prior import mps_prior
from .outliers import outliers
from .pinch import pinch
from .point_sources import mono_depth, privileged
from .quality import quality
from .report import publish, report_dir
from .shapes import shapes
from .tracking import tracking
from .triangulate import triangulate


def build() -> Dag:
    return Dag(stages=[ingest, hand_fusion, actions, correspondence, tracking, epipolar_filter, triangulate, shapes, mps_prior, pinch, episode,
                       outliers, augment, quality], publish=publish, discover=discover,
               report=report_dir)


def build_mono() -> Dag:
    """The ablation with monocular depth (simulated, stages.point_sources) in place of triangulation."""
    return Dag(stages=[ingest, hand_fusion, actions, correspondence, tracking, mono_depth, shapes, mps_prior, pinch, episode, outliers, augment,
                       quality], publish=publish, discover=discover,
               report=report_dir)


def build_privileged() -> Dag:
    """The upper bound: the true keypoints in place of the perceived object points (simulated recordings)."""
    return Dag(stages=[ingest, hand_fusion, actions, correspondence, tracking, privileged, shapes, mps_prior, pinch, episode, outliers, augment,
                       quality], publish=publish, discover=discover,
               report=report_dir)

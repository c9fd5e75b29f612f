"""``mps_prior`` (fan-in): MPS's constant placement error per demonstration, shrunk by a prior learnt from
the demonstrations themselves (empirical Bayes). Not in the paper.

Each demonstration's ``hand_fusion`` measures MPS's constant error as a mean offset m_d (3,) with covariance
S_d (camera frame). With b_d ~ N(0, diag(s^2)) across demonstrations and m_d = b_d + e_d, e_d ~ N(0, S_d),
the method of moments gives s_a^2 = max(0, mean over d of (m_da^2 - S_d,aa)) per axis; each
demonstration's correction is then the posterior mean of b_d (``hand_fusion.shrink``). No number of the
simulator enters: the prior's spread is the data's. Below ``min_demonstrations`` (a lab's first
recordings) the spread cannot be estimated and no correction is made, which the task-level output says.

Outputs: per episode correction_cam_m (3,) (added to MPS's placement, camera frame); task level:
prior_sigma_m (3,), attrs demonstrations, estimated (bool), reason.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stage import TASK_LEVEL, Output, stage

from .hand_fusion import shrink


@dataclass(frozen=True)
class MpsPriorParams:
    enabled: bool = True  # False: MPS's placement as it is (the paper)
    min_demonstrations: int = 5


def prior_spread(means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Per-axis spread (3,) of the errors b_d from their measurements means (D, 3) with covariances
    covs (D, 3, 3): the method of moments, sqrt(max(0, mean(m^2) - mean(diag S)))."""
    var = np.mean(means ** 2, 0) - np.mean(np.diagonal(covs, axis1=1, axis2=2), 0)
    return np.sqrt(np.maximum(var, 0.0))


@stage("mps_prior", upstream=("hand_fusion",), params=MpsPriorParams, fan_in=True)
def mps_prior(inputs, params: MpsPriorParams) -> dict[str, Output]:
    eids = sorted(inputs)
    stats = {e: (np.asarray(inputs[e]["hand_fusion"]["mps_offset_mean"], float),
                 np.asarray(inputs[e]["hand_fusion"]["mps_offset_cov"], float)) for e in eids}
    measured = [e for e in eids if np.all(np.isfinite(stats[e][1]))]
    sigma, reason = np.zeros(3), ""
    if not params.enabled:
        reason = "disabled (the paper: MPS's placement as it is)"
    elif len(measured) < params.min_demonstrations:
        reason = (f"{len(measured)} demonstrations measure MPS's offset, need >= {params.min_demonstrations} to "
                  "learn its spread: no correction")
    else:
        sigma = prior_spread(np.stack([stats[e][0] for e in measured]), np.stack([stats[e][1] for e in measured]))
    out = {e: Output(arrays={"correction_cam_m": shrink(*stats[e], sigma) if e in measured else np.zeros(3)})
           for e in eids}
    out[TASK_LEVEL] = Output(arrays={"prior_sigma_m": sigma},
                             attrs={"demonstrations": len(measured), "estimated": bool(np.any(sigma > 0)),
                                    "reason": reason})
    return out

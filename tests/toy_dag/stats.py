from dataclasses import dataclass

import numpy as np

from pipeline.stage import TASK_LEVEL, Output, stage


@dataclass(frozen=True)
class StatsParams:
    max_mean: float = 1e9  # episodes whose mean exceeds it are dropped


@stage("stats", upstream=("smooth",), params=StatsParams, fan_in=True)
def stats(inputs, params: StatsParams):
    means = {e: float(inp["smooth"]["z"].mean()) for e, inp in inputs.items()}
    mu = float(np.mean(list(means.values())))
    out = {e: Output(arrays={"offset": np.array([m - mu])},
                     drop=f"mean {m:.2f} > {params.max_mean}" if m > params.max_mean else None)
           for e, m in means.items()}
    out[TASK_LEVEL] = Output(arrays={"mean": np.array([mu])}, attrs={"episodes": len(means)})
    return out

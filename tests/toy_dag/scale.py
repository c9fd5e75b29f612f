import time
from dataclasses import dataclass

import numpy as np

from pipeline.stage import Output, stage


@dataclass(frozen=True)
class ScaleParams:
    factor: float = 2.0
    sleep_s: float = 0.0  # wall time per episode (interruption tests)
    work: int = 0  # CPU-bound iterations per episode (benchmarks)


@stage("scale", upstream=("load",), params=ScaleParams)
def scale(inputs, params: ScaleParams) -> Output:
    x = inputs["load"]["x"]
    if params.sleep_s:
        time.sleep(params.sleep_s)
    acc = np.zeros(64)
    rng = np.random.default_rng(0)
    m = rng.standard_normal((64, 64)) / 8.0
    for _ in range(params.work):
        acc = np.tanh(m @ acc + 1.0)
    return Output(arrays={"y": x * params.factor, "work": acc}, attrs={"factor": params.factor})

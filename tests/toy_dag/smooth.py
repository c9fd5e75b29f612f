from dataclasses import dataclass

import numpy as np

from pipeline.stage import Output, stage


@dataclass(frozen=True)
class SmoothParams:
    window: int = 3


@stage("smooth", upstream=("scale",), params=SmoothParams)
def smooth(inputs, params: SmoothParams) -> Output:
    y = inputs["scale"]["y"]
    k = np.ones(params.window) / params.window
    return Output(arrays={"z": np.convolve(y, k, mode="same")})

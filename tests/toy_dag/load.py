import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.stage import Output, stage


@dataclass(frozen=True)
class LoadParams:
    dtype: str = "float64"


@stage("load", params=LoadParams)
def load(inputs, params: LoadParams) -> Output:
    path = Path(inputs.source.path) / "signal.npy"
    if (Path(inputs.source.path) / "BROKEN").exists():
        raise ValueError(f"{path}: recording {inputs.episode_id} is marked broken")
    crash = Path(inputs.source.path) / "CRASH_ONCE"
    if crash.exists():  # simulate a lost worker: the process dies mid-task, once
        crash.unlink()
        os._exit(1)
    if (Path(inputs.source.path) / "HOG").exists():  # a recording whose processing needs too much memory
        import time

        hog = np.ones(800 << 17)  # 800 MB, touched
        time.sleep(5)
        del hog
    x = np.load(path).astype(params.dtype)
    return Output(arrays={"x": x}, attrs={"n": int(x.shape[0])})

from pathlib import Path

import numpy as np

from pipeline.stage import Output, stage


@stage("offset", upstream=("scale",), sidecars=("bias",))
def offset(inputs, params) -> Output:
    """y plus the number in the recording's sidecars/bias/value.txt (0 without one)."""
    f = Path(inputs.source.path) / "sidecars" / "bias" / "value.txt"
    b = float(f.read_text()) if f.exists() else 0.0
    return Output(arrays={"y": inputs["scale"]["y"] + b})

"""``make bench``: every benchmark, figures printed and appended to bench_out/results.json.

    python -m benchmarks.run [--only engine,...]
"""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import time
from pathlib import Path

SUITES = ["engine", "record", "versus", "stages", "resolution", "train", "eval", "policy", "evaluator", "perception"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=",".join(SUITES))
    args = ap.parse_args()
    out = Path("bench_out")
    out.mkdir(exist_ok=True)
    results = {"machine": platform.processor() or platform.machine(), "time": time.strftime("%Y-%m-%d %H:%M:%S")}
    for name in args.only.split(","):
        print(f"== {name}")
        results[name] = importlib.import_module(f"benchmarks.{name}").run(out / name)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    print(f"results in {out / 'results.json'}")


if __name__ == "__main__":
    main()

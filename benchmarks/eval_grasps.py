"""Where an evaluation's grasps land: per episode, the grasped object's offset from the commanded TCP at the first
close, in the gripper's frame (x across the closing axis, y along it, z the approach), over the episodes whose
target point the phone had within ``--max-point-mm`` (the grasp's own error, not a wrong match). The grasp
scatter of docs/benchmarks.md 2026-12-24 (e).

    python -m benchmarks.eval_grasps evals/<task>/<key> [--max-point-mm 30]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def grasp_offsets(eval_dir: Path, max_point_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (E, 3) m, success (E,)) of the episodes of ``eval_dir`` that closed the gripper."""
    rows, ok = [], []
    for f in sorted((eval_dir / "episodes").glob("ep*.json")):
        e = json.loads(f.read_text())
        fg = e.get("first_grasp")
        if not fg or e["point_error_mm"][0] > max_point_mm:
            continue
        T, O = np.array(fg["T_world_tcp_command"]), np.array(fg["T_world_object"])
        rows.append(T[:3, :3].T @ (O[:3, 3] - T[:3, 3]))
        ok.append(bool(e["success"]))
    return np.array(rows).reshape(-1, 3), np.array(ok, bool)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("eval_dir", type=Path)
    ap.add_argument("--max-point-mm", type=float, default=30.0)
    a = ap.parse_args(argv)
    R, ok = grasp_offsets(a.eval_dir, a.max_point_mm)
    if not len(R):
        raise SystemExit(f"{a.eval_dir}: no episode closed the gripper with its target point within {a.max_point_mm} mm")
    mm = 1e3 * R
    print(f"{a.eval_dir}: {len(R)} grasps ({int(ok.sum())} successes), object from the commanded TCP, mm (x, y, z)")
    print(f"mean {', '.join(f'{v:.1f}' for v in mm.mean(0))}; standard deviation {', '.join(f'{v:.1f}' for v in mm.std(0))}")
    print(f"|x| > 12 mm: {int((np.abs(mm[:, 0]) > 12).sum())} grasps, {int((np.abs(mm[~ok, 0]) > 12).sum())} of them failures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

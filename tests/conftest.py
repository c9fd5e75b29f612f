import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))  # the toy DAG package used by the engine tests

"""Differential IK for the Panda's TCP with mink: a frame task on the TCP site, a posture task towards
home, joint-range and velocity limits, the DAQP QP solver."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .franka import HOME, JOINTS, VELOCITY_LIMITS


@dataclass(frozen=True)
class IKParams:
    dt: float = 0.02
    iterations: int = 200
    position_tol_m: float = 5e-4
    rotation_tol_rad: float = 5e-3
    posture_cost: float = 1e-3
    orientation_cost: float = 1.0


class PandaIK:
    """``solve(T_world_tcp, q0) -> q (7,)`` on a MuJoCo model holding the Panda (joints joint1..7)."""

    def __init__(self, model, params: IKParams | None = None, site: str = "tcp"):
        import mink

        self.mink, self.model, self.p = mink, model, params or IKParams()
        self.cfg = mink.Configuration(model)
        self.qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in JOINTS])
        self.frame = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=self.p.orientation_cost)
        self.posture = mink.PostureTask(model, cost=self.p.posture_cost)
        q_home = self.cfg.q.copy()
        q_home[self.qadr] = HOME
        self.posture.set_target(q_home)
        self.limits = [mink.ConfigurationLimit(model),
                       mink.VelocityLimit(model, {j: v for j, v in zip(JOINTS, VELOCITY_LIMITS)})]
        self.site = site

    def solve(self, T_world_tcp: np.ndarray, q0: np.ndarray, full_q: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Joint angles (7,) bringing the TCP to ``T_world_tcp`` from ``q0`` (7,); also the final position error (m)."""
        q = (full_q.copy() if full_q is not None else self.cfg.q.copy())
        q[self.qadr] = q0
        self.cfg.update(q)
        self.frame.set_target(self.mink.SE3.from_matrix(T_world_tcp))
        err = np.inf
        for _ in range(self.p.iterations):
            v = self.mink.solve_ik(self.cfg, [self.frame, self.posture], self.p.dt, "daqp", damping=1e-6, limits=self.limits)
            self.cfg.integrate_inplace(v, self.p.dt)
            e = self.frame.compute_error(self.cfg)
            err = float(np.linalg.norm(e[:3]))
            if err < self.p.position_tol_m and np.linalg.norm(e[3:]) < self.p.rotation_tol_rad:
                break
        return self.cfg.q[self.qadr].copy(), err

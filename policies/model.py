"""The point policy: a transformer over object-point tokens and action-history tokens.

Tokens: one per object point (its xyz through a linear map plus a learned embedding of which point it is:
point identity is what the labels give), one per history step (the 7-vector plus a learned step
embedding), and one readout token. A non-causal encoder (every input is observed), then a deterministic
head from the readout token to the chunk of the next ``chunk`` actions (chunk, 7): the release's MLP, or
(default here) the pointer head below, which places the grasp on the object's own points.
Loss: the Gaussian negative log-likelihood with a fixed sigma, i.e. squared error / (2 sigma^2), weighted
3/4 on positions and 1/4 on the gripper (the release).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class PolicyConfig:
    points: int = 11
    history: int = 10  # h
    chunk: int = 10  # l
    width: int = 96  # sized for a 2-core CPU (the release's recipe: RELEASE below)
    layers: int = 2
    heads: int = 4
    dropout: float = 0.1
    sigma: float = 0.1
    position_weight: float = 0.75
    gripper_weight: float = 0.25
    # "hand" (default here): positions enter relative to the current hand (the midpoint of the last history
    # action's tips) and the output is moved back, so the policy is exactly translation-equivariant; at 1500
    # CPU steps it halves the held-out next-action error (2.4 vs 4.5 cm, docs/benchmarks.md). "camera": the
    # release's absolute first-camera-frame inputs and outputs
    frame: str = "hand"
    # "mlp": the release's head, the chunk straight out of an MLP. "pointer": per chunk step, the tips'
    # midpoint is an affine combination of anchors (the object points and the last midpoint: softmax weights
    # summing to 1) plus an offset, and the half thumb-to-index vector a linear combination of the object
    # points about their centroid plus an offset; so a grasp lands on the object's own points, closing along
    # a direction the object's own shape gives, rather than on coordinates an MLP regresses (measured in
    # docs/benchmarks.md)
    head: str = "pointer"
    # "camera": the store's first camera frame as it is (the paper). "gravity": rotated per episode into a
    # gravity-aligned frame heading from the start hand to the objects (policies.frames), so the policy sees
    # the same numbers from any camera pose
    orient: str = "gravity"
    # not in the paper (pointer head only): the midpoint also gets a linear combination of the object points
    # about their centroid, as the half-vector does, so an offset from an anchor can be "12 cm behind the
    # board's near edge, along the board" and turn with the objects; the plain offset is fixed in the
    # policy's frame and the softmax weights cannot leave the anchors' hull. Chosen on `dev` (broom 5/15 ->
    # 13/15, book 6/15 -> 8/15, docs/benchmarks.md 2026-12-18 (d)). False: anchors + offset only
    mid_spread: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


# the release's GPU recipe (facts.md: 4 layers, 2 heads, 512 wide, dropout 0.1, batch 512, 400k steps)
RELEASE = PolicyConfig(width=512, layers=4, heads=2, dropout=0.1, frame="camera", head="mlp", orient="camera")


class PointPolicy(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        self.point_in = nn.Linear(3, d)
        self.point_id = nn.Parameter(torch.randn(cfg.points, d) * 0.02)
        self.action_in = nn.Linear(7, d)
        self.step_id = nn.Parameter(torch.randn(cfg.history, d) * 0.02)
        self.readout = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        layer = nn.TransformerEncoderLayer(d, cfg.heads, 4 * d, cfg.dropout, batch_first=True, norm_first=True,
                                           activation="gelu")
        self.trunk = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        if cfg.head == "mlp":
            out = cfg.chunk * 7
        elif cfg.head == "pointer":
            out = cfg.chunk * self._pointer_width(cfg.points, cfg.mid_spread)
        else:
            raise ValueError(f"policy head must be 'mlp' or 'pointer', got {cfg.head!r}")
        self.head = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, out))

    def forward(self, points: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3), history (B, h, 7) -> chunk (B, l, 7)."""
        B = points.shape[0]
        if points.shape[1] != self.cfg.points or history.shape[1] != self.cfg.history:
            raise ValueError(f"policy built for {self.cfg.points} points and history {self.cfg.history}, "
                             f"got {tuple(points.shape)} and {tuple(history.shape)}")
        if self.cfg.frame == "hand":
            o = 0.5 * (history[:, -1, 0:3] + history[:, -1, 3:6])  # (B, 3) the hand now
            shift = torch.cat([o, o, torch.zeros_like(o[:, :1])], 1)[:, None]  # (B, 1, 7)
            points, history = points - o[:, None], history - shift
        elif self.cfg.frame != "camera":
            raise ValueError(f"policy frame must be 'camera' or 'hand', got {self.cfg.frame!r}")
        tok = torch.cat([self.readout.expand(B, -1, -1), self.point_in(points) + self.point_id,
                         self.action_in(history) + self.step_id], 1)
        z = self.norm(self.trunk(tok))[:, 0]
        out = self.head(z).view(B, self.cfg.chunk, 7) if self.cfg.head == "mlp" else self._pointer(z, points, history)
        return out + shift if self.cfg.frame == "hand" else out

    @staticmethod
    def _pointer_width(n_points: int, mid_spread: bool = False) -> int:
        """Per chunk step: midpoint weights (N + 1) and offset (3), half-vector coefficients (N) and offset (3),
        gripper (1); with ``mid_spread`` the midpoint's spread coefficients (N) last."""
        return (n_points + 1) + 3 + n_points + 3 + 1 + (n_points if mid_spread else 0)

    def _pointer(self, z: torch.Tensor, points: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """z (B, d), points (B, N, 3), history (B, h, 7), all in the model's frame -> chunk (B, l, 7)."""
        B, N, l = points.shape[0], self.cfg.points, self.cfg.chunk
        last_mid = 0.5 * (history[:, -1:, 0:3] + history[:, -1:, 3:6])  # (B, 1, 3)
        anchors = torch.cat([points, last_mid], 1)  # (B, N + 1, 3)
        spread = points - points.mean(1, keepdim=True)  # (B, N, 3) about the centroid: translation-free
        raw = self.head(z).view(B, l, self._pointer_width(N, self.cfg.mid_spread))
        i = 0
        w_mid, i = raw[..., i:i + N + 1], i + N + 1
        off_mid, i = raw[..., i:i + 3], i + 3
        c_half, i = raw[..., i:i + N], i + N
        off_half, i = raw[..., i:i + 3], i + 3
        grip, i = raw[..., i:i + 1], i + 1
        mid = torch.einsum("bla,bac->blc", w_mid.softmax(-1), anchors) + off_mid  # (B, l, 3)
        if self.cfg.mid_spread:
            mid = mid + torch.einsum("bln,bnc->blc", raw[..., i:i + N], spread)
        half = torch.einsum("bln,bnc->blc", c_half, spread) + off_half  # (B, l, 3): index - mid
        return torch.cat([mid - half, mid + half, grip], -1)

    def loss(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """pred, target (B, l, 7) -> (total, its parts)."""
        nll = (pred - target) ** 2 / (2 * self.cfg.sigma ** 2)
        pos, grip = nll[..., :6].mean(), nll[..., 6].mean()
        total = self.cfg.position_weight * pos + self.cfg.gripper_weight * grip
        return total, {"position": float(pos.detach()), "gripper": float(grip.detach())}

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

import numpy as np
import torch
from torch import nn

# the mixture's learnt position standard deviations lie within 1 mm .. 20 cm (a sigmoid of the head's output,
# so that no bound stops the gradient); the gripper's keeps the fixed ``sigma``: a +-1 target a mode can hit
# exactly would otherwise shrink its sigma without end and decide every mode's weight
LOG_SIGMA_MIN, LOG_SIGMA_MAX = float(np.log(1e-3)), float(np.log(0.2))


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
    # not in the paper (the release feeds metres as they are): positions (xyz of points and history, in the
    # model's frame) are multiplied by this before their linear embeddings. In metres a history step moves
    # 1-3 cm, so its tokens differ by a few hundredths against embedding biases and dropout noise of order
    # one, and the policy under-reads the hand's own motion (see docs/benchmarks.md). 1.0: as the release
    embed_scale: float = 1.0
    # not in the paper (its head is deterministic): > 1 makes the head a mixture of ``modes`` Gaussians over
    # the whole chunk, each with its own mean chunk (built as ``head`` says), a learnt standard deviation per
    # action dimension and a weight, trained by the mixture's negative log-likelihood (BAKU's GMM head, which
    # the paper's architecture comes from). ``forward`` returns the most probable mode's chunk, so where the
    # demonstrations go two ways from one state (turn now or a step later) the robot follows one of them
    # instead of their mean. 1: the deterministic head and the fixed-sigma loss
    modes: int = 1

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
        if cfg.modes < 1:
            raise ValueError(f"policy modes must be >= 1, got {cfg.modes}")
        self.mode_width = out
        if cfg.modes > 1:
            out = cfg.modes * (out + 1 + 6)  # per mode: its chunk, its weight's logit, its log-sigma per position
        self.head = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, out))

    def forward(self, points: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3), history (B, h, 7) -> chunk (B, l, 7): the most probable mode's mean."""
        means, logits, _ = self.mixture(points, history)
        if self.cfg.modes == 1:
            return means[:, 0]
        return means[torch.arange(len(means)), logits.argmax(-1)]

    def mixture(self, points: torch.Tensor, history: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """points (B, N, 3), history (B, h, 7) -> (mean chunks (B, K, l, 7), mode logits (B, K), log-sigmas
        (B, K, 7) or None for the deterministic head), K = ``modes``."""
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
        k = self.cfg.embed_scale
        h_in = history if k == 1.0 else torch.cat([k * history[..., :6], history[..., 6:]], -1)
        tok = torch.cat([self.readout.expand(B, -1, -1), self.point_in(k * points) + self.point_id,
                         self.action_in(h_in) + self.step_id], 1)
        z = self.norm(self.trunk(tok))[:, 0]
        K, l = self.cfg.modes, self.cfg.chunk
        raw = self.head(z).view(B, K, -1)
        chunks, logits = raw[..., :self.mode_width], raw[..., self.mode_width] if K > 1 else raw.new_zeros(B, 1)
        log_sigma = None
        if K > 1:
            pos = LOG_SIGMA_MIN + (LOG_SIGMA_MAX - LOG_SIGMA_MIN) * torch.sigmoid(raw[..., self.mode_width + 1:])
            log_sigma = torch.cat([pos, pos.new_full((B, K, 1), float(np.log(self.cfg.sigma)))], -1)
        flat = chunks.reshape(B * K, self.mode_width)
        if self.cfg.head == "mlp":
            out = flat.view(B * K, l, 7)
        else:
            rep = lambda x: x.repeat_interleave(K, 0)  # noqa: E731  (B, ...) -> (B K, ...)
            out = self._pointer_raw(flat.view(B * K, l, -1), rep(points), rep(history))
        out = out.view(B, K, l, 7)
        return (out + shift[:, None] if self.cfg.frame == "hand" else out), logits, log_sigma

    @staticmethod
    def _pointer_width(n_points: int, mid_spread: bool = False) -> int:
        """Per chunk step: midpoint weights (N + 1) and offset (3), half-vector coefficients (N) and offset (3),
        gripper (1); with ``mid_spread`` the midpoint's spread coefficients (N) last."""
        return (n_points + 1) + 3 + n_points + 3 + 1 + (n_points if mid_spread else 0)

    def _pointer_raw(self, raw: torch.Tensor, points: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """raw (B, l, pointer width) from the head, points (B, N, 3), history (B, h, 7), all in the model's
        frame -> chunk (B, l, 7)."""
        N = self.cfg.points
        last_mid = 0.5 * (history[:, -1:, 0:3] + history[:, -1:, 3:6])  # (B, 1, 3)
        anchors = torch.cat([points, last_mid], 1)  # (B, N + 1, 3)
        spread = points - points.mean(1, keepdim=True)  # (B, N, 3) about the centroid: translation-free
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
        """pred, target (B, l, 7) -> (total, its parts): the fixed-sigma loss of one chunk (the release's)."""
        nll = (pred - target) ** 2 / (2 * self.cfg.sigma ** 2)
        pos, grip = nll[..., :6].mean(), nll[..., 6].mean()
        total = self.cfg.position_weight * pos + self.cfg.gripper_weight * grip
        return total, {"position": float(pos.detach()), "gripper": float(grip.detach())}

    def training_loss(self, points: torch.Tensor, history: torch.Tensor, target: torch.Tensor
                      ) -> tuple[torch.Tensor, dict[str, float]]:
        """points (B, N, 3), history (B, h, 7), target (B, l, 7) -> (loss to minimise, its parts). The
        deterministic head: ``loss``. The mixture: its negative log-likelihood per action value, each
        dimension's log-density weighted as ``loss`` weights its squared error (3/4 over the 6 positions,
        1/4 on the gripper), plus the chosen mode's fixed-sigma ``loss`` parts for the log."""
        means, logits, log_sigma = self.mixture(points, history)
        if self.cfg.modes == 1:
            return self.loss(means[:, 0], target)
        c = means.new_tensor([self.cfg.position_weight / 6] * 6 + [self.cfg.gripper_weight]) * 7  # (7,)
        sig = log_sigma.exp()[:, :, None]  # (B, K, 1, 7)
        ll = -0.5 * ((target[:, None] - means) / sig) ** 2 - log_sigma[:, :, None] - 0.5 * np.log(2 * np.pi)
        per_mode = (ll * c).sum((-1, -2))  # (B, K)
        nll = -torch.logsumexp(logits.log_softmax(-1) + per_mode, -1).mean() / (self.cfg.chunk * 7)
        _, parts = self.loss(means[torch.arange(len(means)), logits.argmax(-1)], target)
        return nll, parts

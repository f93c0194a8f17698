"""Seq2seq GRU motion model in the style of Martinez et al. 2017, with an additive δ input.

Encoder: a GRU over the observed states ``s_0 .. s_{t-2}``. Decoder: GRU cell(s), a linear
output and a residual connection, started from the last observed state ``s_{t-1}``::

    x_0 = s_{t-1}
    h_k = GRU(x_{k-1}, h_{k-1})          (k = 1..T)
    s_k = x_{k-1} + W h_k + b            (residual: each step predicts the change of state)
    x_k = s̃_k = s_k + δ_k                (what is fed back, and what the prediction is)

Everything runs on normalised states ``(s - mean) / std``; δ is in those normalised units, so
``‖δ‖²`` weighs each DOF by its spread in the training data. The fed-back outputs are *not*
detached, so gradients reach δ through every later step (trajectory optimisation needs that).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn


@dataclass
class GRUConfig:
    """Model and data configuration; saved inside every checkpoint."""

    state_dim: int
    hidden_size: int = 128
    num_layers: int = 1
    fps: float = 24.0
    observed_frames: int = 24  # 1 s at 24 Hz
    predicted_frames: int = 12  # 0.5 s at 24 Hz (training horizon, as in the paper)
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.state_dim < 1 or self.hidden_size < 1 or self.num_layers < 1:
            raise ValueError(f"bad GRU config {self}")
        if self.fps <= 0 or round(self.fps) % 8 != 0 or abs(self.fps - round(self.fps)) > 1e-9:
            raise ValueError(
                f"fps must be a positive multiple of 8 so that 125 ms horizons fall on frames, got {self.fps}")

    def to_dict(self) -> dict:
        return asdict(self)


class MotionGRU(nn.Module):
    """The seq2seq GRU; see the module docstring for the equations."""

    def __init__(self, cfg: GRUConfig, mean: np.ndarray | None = None, std: np.ndarray | None = None,
                 angular_mask: np.ndarray | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        d, h, nl = cfg.state_dim, cfg.hidden_size, cfg.num_layers
        self.encoder = nn.GRU(d, h, nl, batch_first=True)
        self.cells = nn.ModuleList([nn.GRUCell(d if i == 0 else h, h) for i in range(nl)])
        self.out = nn.Linear(h, d)
        with torch.no_grad():  # start near the zero-velocity solution, as residual models like
            self.out.weight.mul_(0.1)
            self.out.bias.zero_()
        mean = np.zeros(d) if mean is None else np.asarray(mean, dtype=float)
        std = np.ones(d) if std is None else np.asarray(std, dtype=float)
        mask = np.zeros(d, dtype=bool) if angular_mask is None else np.asarray(angular_mask, dtype=bool)
        if mean.shape != (d,) or std.shape != (d,) or mask.shape != (d,):
            raise ValueError(f"normalisation must have shape ({d},)")
        if not np.all(std > 0) or not np.all(np.isfinite(mean)):
            raise ValueError("normalisation std must be positive and mean finite")
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        self.register_buffer("angular_mask", torch.as_tensor(mask))

    # -- normalisation -------------------------------------------------------------------
    def normalize(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.mean) / self.std

    def denormalize(self, s_n: torch.Tensor) -> torch.Tensor:
        return s_n * self.std + self.mean

    # -- network ---------------------------------------------------------------------------
    def encode(self, observed_n: torch.Tensor) -> torch.Tensor:
        """Hidden state [layers, B, H] after the encoder has read all observed frames but the last."""
        b = observed_n.shape[0]
        h0 = observed_n.new_zeros(self.cfg.num_layers, b, self.cfg.hidden_size)
        if observed_n.shape[1] < 2:
            return h0
        _, h = self.encoder(observed_n[:, :-1], h0)
        return h

    def decode(self, h: torch.Tensor, x0_n: torch.Tensor, steps: int,
               delta_n: torch.Tensor | None = None) -> torch.Tensor:
        """Roll the decoder ``steps`` times from ``x0_n`` [B, D]; returns s̃ [B, steps, D] (normalised)."""
        if delta_n is not None and delta_n.shape[-2:] != (steps, self.cfg.state_dim):
            raise ValueError(f"delta must be [B, {steps}, {self.cfg.state_dim}], got {tuple(delta_n.shape)}")
        hs = list(h.unbind(0))
        x = x0_n
        outs = []
        for k in range(steps):
            inp = x
            for i, cell in enumerate(self.cells):
                hs[i] = cell(inp, hs[i])
                inp = hs[i]
            x = x + self.out(inp)
            if delta_n is not None:
                x = x + delta_n[:, k]
            outs.append(x)
        return torch.stack(outs, dim=1)

    def forward(self, observed: torch.Tensor, steps: int, delta_n: torch.Tensor | None = None) -> torch.Tensor:
        """Predict ``steps`` states after ``observed`` [B, t, D] (raw units); returns raw [B, steps, D]."""
        if observed.ndim != 3 or observed.shape[-1] != self.cfg.state_dim:
            raise ValueError(f"observed must be [B, t, {self.cfg.state_dim}], got {tuple(observed.shape)}")
        obs_n = self.normalize(observed)
        h = self.encode(obs_n)
        return self.denormalize(self.decode(h, obs_n[:, -1], steps, delta_n))


def wrapped_error(pred: torch.Tensor, target: torch.Tensor, angular_mask: torch.Tensor) -> torch.Tensor:
    """Elementwise difference with angles wrapped to (-π, π] (QuaterNet's 2π wrap-around)."""
    diff = pred - target
    wrapped = torch.atan2(torch.sin(diff), torch.cos(diff))
    return torch.where(angular_mask, wrapped, diff)


def wrapped_mse(pred: torch.Tensor, target: torch.Tensor, angular_mask: torch.Tensor) -> torch.Tensor:
    """Mean squared wrap-around error in raw units (metres and radians)."""
    return wrapped_error(pred, target, angular_mask).pow(2).mean()

"""Seq2seq GRU motion model in the style of Martinez et al. 2017, with an additive δ input.

Encoder: a GRU over the observed states ``s_0 .. s_{t-2}``. Decoder: GRU cell(s), a linear
output and a residual connection, started from the last observed state ``s_{t-1}``::

    x_0 = s_{t-1}
    h_k = GRU(x_{k-1}, h_{k-1})          (k = 1..T)
    s_k = x_{k-1} + c ⊙ (W h_k + b)      (residual: each step predicts the change of state;
                                          c is a fixed per-DOF scale, the typical one-frame change)
    (or, with a velocity residual, s_k = x_{k-1} + α ⊙ (x_{k-1} - x_{k-2}) + c ⊙ (W h_k + b):
     the last velocity, damped per DOF by α ∈ (0, 1) ("damped", α learned) or α = 1 ("velocity");
     a damped decoder starts from x_{-1} = x_0 - v / α, v the last observed velocity, so that
     without corrections it moves by v, α v, α² v, ...)
    x_k = s̃_k = s_k + δ_k                (what is fed back, and what the prediction is)

Everything runs on normalised states ``(s - mean) / std``; δ is in those normalised units, so
``‖δ‖²`` weighs each DOF by its spread in the training data. The fed-back outputs are *not*
detached, so gradients reach δ through every later step (trajectory optimisation needs that).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from trajopt_nlp.canonical import MODES, BaseFrame

RESIDUALS = ("position", "velocity", "damped")


def check_model_fps(fps: float) -> float:
    """A model's frame rate must be a whole multiple of 8 Hz (8, 16, 24, 32, 40, ...), so that the evaluation's
    125 ms horizons fall on frames; any file rate is resampled to it."""
    if not (math.isfinite(fps) and fps > 0 and round(fps) % 8 == 0 and abs(fps - round(fps)) <= 1e-9):
        raise ValueError(f"the model's fps must be a positive multiple of 8 (8, 16, 24, 32, 40, ...) so that 125 ms "
                         f"horizons fall on frames, got {fps:g}; the files' own rate may be anything (resampled)")
    return float(round(fps))


@dataclass
class GRUConfig:
    """Model and data configuration; saved inside every checkpoint."""

    state_dim: int
    hidden_size: int = 128
    num_layers: int = 1
    fps: float = 24.0
    observed_frames: int = 24  # 1 s at 24 Hz
    predicted_frames: int = 12  # 0.5 s at 24 Hz (training horizon, as in the paper)
    canonical: str = "yaw_translation"  # base frame the network sees; see trajopt_nlp.canonical
    relative: bool = True  # the network sees states relative to the last observed one (normalised units)
    residual: str = "position"  # "position": x_k = x_{k-1} + out; "velocity": x_k = 2 x_{k-1} - x_{k-2} + out;
    # "damped": x_k = x_{k-1} + α ⊙ (x_{k-1} - x_{k-2}) + out, α = sigmoid(learned per-DOF logit)
    damping_init: float = 0.85  # initial α of a "damped" residual (per 1/fps frame)
    dropout: float = 0.0  # training only: dropout on the decoder's start state and on the output layer's input
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.state_dim < 1 or self.hidden_size < 1 or self.num_layers < 1:
            raise ValueError(f"bad GRU config {self}")
        check_model_fps(self.fps)
        if self.residual not in RESIDUALS:
            raise ValueError(f"residual must be one of {RESIDUALS}, got {self.residual!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if not 0.0 < self.damping_init < 1.0:
            raise ValueError(f"damping_init must lie in (0, 1), got {self.damping_init}")
        if self.canonical not in MODES:
            raise ValueError(f"canonical must be one of {MODES}, got {self.canonical!r}")

    def to_dict(self) -> dict:
        return asdict(self)


class MotionGRU(nn.Module):
    """The seq2seq GRU; see the module docstring for the equations."""

    def __init__(self, cfg: GRUConfig, mean: np.ndarray | None = None, std: np.ndarray | None = None,
                 angular_mask: np.ndarray | None = None, out_scale: np.ndarray | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        d, h, nl = cfg.state_dim, cfg.hidden_size, cfg.num_layers
        self.encoder = nn.GRU(d, h, nl, batch_first=True)
        self.cells = nn.ModuleList([nn.GRUCell(d if i == 0 else h, h) for i in range(nl)])
        self.out = nn.Linear(h, d)
        self.drop = nn.Dropout(cfg.dropout)  # identity in eval mode, so exports and predictions ignore it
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
        # The linear output is scaled per DOF by the typical one-frame change (in normalised units), so
        # the network outputs unit-scale velocities and the optimiser's step size fits all DOF.
        scale = np.ones(d) if out_scale is None else np.asarray(out_scale, dtype=float)
        if scale.shape != (d,) or not np.all(scale > 0):
            raise ValueError(f"out_scale must be positive with shape ({d},)")
        self.register_buffer("out_scale", torch.as_tensor(scale, dtype=torch.float32))
        if cfg.residual == "damped":  # α = sigmoid(logit) per DOF, learned with the rest
            a = cfg.damping_init
            self.damping_logit = nn.Parameter(torch.full((d,), float(np.log(a / (1 - a)))))

    def damping(self) -> torch.Tensor | None:
        """The per-DOF α of the velocity term (ones for "velocity"), or None for a position residual."""
        if self.cfg.residual == "damped":
            return torch.sigmoid(self.damping_logit)
        if self.cfg.residual == "velocity":
            return torch.ones_like(self.out_scale)
        return None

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
               delta_n: torch.Tensor | None = None, x_prev_n: torch.Tensor | None = None,
               return_corrections: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Roll the decoder ``steps`` times from ``x0_n`` [B, D]; returns s̃ [B, steps, D] (network units).

        With a velocity or damped residual the previous state ``x_prev_n`` is needed too. With
        ``return_corrections`` it also returns the linear outputs ``W h_k + b`` [B, steps, D] (the
        learned change beyond the residual, in units of ``out_scale``; training can penalise them).
        """
        if delta_n is not None and delta_n.shape[-2:] != (steps, self.cfg.state_dim):
            raise ValueError(f"delta must be [B, {steps}, {self.cfg.state_dim}], got {tuple(delta_n.shape)}")
        alpha = self.damping()
        if alpha is not None and x_prev_n is None:
            raise ValueError("a velocity-residual decoder needs x_prev_n")
        hs = list(self.drop(h).unbind(0))
        x, xp = x0_n, x_prev_n
        outs, corrs = [], []
        for k in range(steps):
            x_next, hs, corr = self._step(x, xp, hs, alpha)
            x, xp = x_next, x
            if delta_n is not None:
                x = x + delta_n[:, k]
            outs.append(x)
            corrs.append(corr)
        if return_corrections:
            return torch.stack(outs, dim=1), torch.stack(corrs, dim=1)
        return torch.stack(outs, dim=1)

    def _step(self, x: torch.Tensor, xp: torch.Tensor | None, hs: list[torch.Tensor],
              alpha: torch.Tensor | None) -> tuple[torch.Tensor, list[torch.Tensor], torch.Tensor]:
        """One decoder step without δ: ``(x_next, hidden states, correction W h + b)``."""
        hs = list(hs)
        inp = x
        for i, cell in enumerate(self.cells):
            hs[i] = cell(inp, hs[i])
            inp = hs[i]
        corr = self.out(self.drop(inp))
        if alpha is not None:
            return x + alpha * (x - xp) + self.out_scale * corr, hs, corr
        return x + self.out_scale * corr, hs, corr

    def process_residuals(self, h: torch.Tensor, x0_n: torch.Tensor, targets_n: torch.Tensor,
                          x_prev_n: torch.Tensor | None = None) -> torch.Tensor:
        """The δ_k [B, T, D] that make the decoder reproduce ``targets_n`` [B, T, D] exactly (teacher forcing).

        Each step is run from the true previous states, so δ_k = x_k − f(x_{k-1}, h_{k-1}) is the
        model's one-step residual: the process noise of the additive-δ model, in network units.
        """
        alpha = self.damping()
        hs = list(h.unbind(0))
        x, xp = x0_n, x_prev_n
        out = []
        for k in range(targets_n.shape[1]):
            x_next, hs, _ = self._step(x, xp, hs, alpha)
            out.append(targets_n[:, k] - x_next)
            x, xp = targets_n[:, k], x
        return torch.stack(out, dim=1)

    def prepare(self, observed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Encoder state, decoder start and offset for raw observed windows [B, t, D].

        Returns ``(h [layers, B, H], x0 [B, D], offset [B, D], x_prev [B, D])``: the decoder runs from ``x0`` in
        network coordinates, and a network state ``x`` is the normalised state ``x + offset``. With
        ``cfg.relative`` the network coordinates are relative to the last observed frame (offset =
        that frame, x0 = 0), which keeps a subject's own pose offsets out of the dynamics.
        """
        if observed.ndim != 3 or observed.shape[-1] != self.cfg.state_dim:
            raise ValueError(f"observed must be [B, t, {self.cfg.state_dim}], got {tuple(observed.shape)}")
        obs_n = self.normalize(observed)
        offset = obs_n[:, -1] if self.cfg.relative else torch.zeros_like(obs_n[:, -1])
        net = obs_n - offset[:, None]
        x0 = net[:, -1]
        x_prev = net[:, -2] if net.shape[1] > 1 else x0
        if self.cfg.residual == "damped":
            # the first step continues the last observed velocity v in full, later ones damp it:
            # x_1 = x_0 + v, x_2 = x_1 + α v, ...; i.e. the carry starts at x_0 - v / α
            x_prev = x0 - (x0 - x_prev) / self.damping()
        return self.encode(net), x0, offset, x_prev

    def forward(self, observed: torch.Tensor, steps: int, delta_n: torch.Tensor | None = None) -> torch.Tensor:
        """Predict ``steps`` states after ``observed`` [B, t, D] (raw units); returns raw [B, steps, D]."""
        h, x0, offset, x_prev = self.prepare(observed)
        return self.denormalize(self.decode(h, x0, steps, delta_n, x_prev) + offset[:, None])

    def predict_world(self, observed: np.ndarray, steps: int) -> np.ndarray:
        """Unconditioned prediction for world-frame windows [B, t, D] (numpy), returned in the world frame.

        Each window is mapped into the canonical base frame of its last observed state, predicted,
        and mapped back.
        """
        observed = np.asarray(observed, dtype=float)
        frames = [BaseFrame.of_state(o[-1], self.cfg.canonical) for o in observed]
        canon = np.stack([f.to_canonical(o) for f, o in zip(frames, observed, strict=True)])
        dtype = next(self.parameters()).dtype
        with torch.no_grad():
            pred = self(torch.as_tensor(canon, dtype=dtype), steps).double().numpy()
        return np.stack([f.to_world(p) for f, p in zip(frames, pred, strict=True)])


def wrapped_error(pred: torch.Tensor, target: torch.Tensor, angular_mask: torch.Tensor) -> torch.Tensor:
    """Elementwise difference with angles wrapped to (-π, π] (QuaterNet's 2π wrap-around)."""
    diff = pred - target
    wrapped = torch.atan2(torch.sin(diff), torch.cos(diff))
    return torch.where(angular_mask, wrapped, diff)


def wrapped_mse(pred: torch.Tensor, target: torch.Tensor, angular_mask: torch.Tensor) -> torch.Tensor:
    """Mean squared wrap-around error in raw units (metres and radians)."""
    return wrapped_error(pred, target, angular_mask).pow(2).mean()

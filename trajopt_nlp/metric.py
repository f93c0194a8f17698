"""The metric in which the size of the additive inputs δ is measured: ‖δ‖²_M = Σ_k s_k⁻² δ_kᵀ M δ_k.

Which motion reaches the goal "with the least change" depends entirely on this metric, so it is a
first-class, selectable part of the problem:

* ``identity``: M = I in the model's normalised units (Kratzer et al.; each DOF weighed by its
  spread in the training data).
* ``diagonal``: per-DOF weights, M = diag(w). By default w = 1 / Σ_dd of the learned noise below
  (independent DOF); :meth:`DeltaMetric.diagonal` takes any weights.
* ``learned``: the probabilistic reading of the method. The δ_k are the GRU's process noise,
  δ_k ~ N(0, Σ), and minimising Σ_k δ_kᵀΣ⁻¹δ_k + λ‖r‖² gives the MAP trajectory given a noisy
  observation of the goal. Σ is full D x D, estimated from the model's own residuals on training
  data (:func:`estimate_process_noise`, with Ledoit–Wolf shrinkage) and stored in the checkpoint.

Σ is the **long-run** covariance of the one-step residuals: the covariance of their sum over the
model's training horizon, divided by its length. The one-step residuals δ_k = x_k − f(x_{k-1}, h_{k-1})
(teacher forcing) are correlated in time: part of them is capture jitter that the next step undoes,
part a drift that persists. Only the persistent part moves a prediction, and their sum keeps just
that. A per-step covariance of the one-step residuals rates the jittery first steps as cheap, and
the goal then bends the body at once (much worse than the GRU at 125 ms in development runs); the
long-run one does not.

``ramp`` γ ≥ 0 is a time-varying weight: step k of T (1-based) gets the scale s_k = (k / T)^γ, so
early changes cost more and the prediction stays on the network's own short-term motion.

Every metric is applied by the reparametrisation δ_k = s_k L z_k with L Lᵀ = M⁻¹, so the decision
variables z are white (cost ‖z‖²) and every solver, including Gauss–Newton's 3 x 3 Woodbury
step, works unchanged. ``identity`` with γ = 0 has δ = z.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import casadi as ca
import numpy as np
import torch

METRICS = ("identity", "diagonal", "learned")
#: Checkpoint key of the process-noise estimate.
NOISE_KEY = "process_noise"


@dataclass(frozen=True)
class ProcessNoise:
    """Long-run covariance Σ [D, D] of the decoder's one-step residuals (network units)."""

    cov: np.ndarray
    shrinkage: float  # the Ledoit–Wolf intensity used
    n_samples: int
    steps: int  # the residual sums run over this many decoder steps
    source: str = ""

    def __post_init__(self) -> None:
        c = np.asarray(self.cov, dtype=float)
        if c.ndim != 2 or c.shape[0] != c.shape[1] or len(c) < 1:
            raise ValueError(f"process-noise covariance must be [D, D], got {c.shape}")
        if not np.all(np.isfinite(c)) or not np.allclose(c, c.T):
            raise ValueError("process-noise covariance must be finite and symmetric")
        if np.linalg.eigvalsh(c)[0] <= 0:
            raise ValueError("process-noise covariance must be positive definite")

    @property
    def dim(self) -> int:
        return int(self.cov.shape[0])

    def to_dict(self) -> dict:
        return {"cov": torch.as_tensor(self.cov), "shrinkage": float(self.shrinkage),
                "n_samples": int(self.n_samples), "steps": int(self.steps), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> ProcessNoise:
        return cls(np.asarray(d["cov"], dtype=float), float(d["shrinkage"]), int(d["n_samples"]), int(d["steps"]),
                   str(d.get("source", "")))


def ledoit_wolf(x: np.ndarray) -> tuple[np.ndarray, float]:
    """Shrunk second-moment matrix of samples ``x`` [n, D] (zero mean assumed: δ = 0 is the prior's mode).

    The correlations are shrunk toward the identity with the Ledoit–Wolf (2004) intensity
    ρ = min(1, b̄² / d²), b̄² = (1/n²) Σ_i ‖y_i y_iᵀ − R‖²_F, d² = ‖R − I‖²_F, on the standardised
    samples y = x / σ; the variances are kept. Returns (Σ, ρ).
    """
    x = np.asarray(x, dtype=float)
    n, d = x.shape
    if n < 2:
        raise ValueError("need at least two samples to estimate a covariance")
    sig = np.sqrt(np.maximum((x ** 2).mean(axis=0), 1e-12))
    y = x / sig
    r = y.T @ y / n
    # Σ_i ‖y_i y_iᵀ − R‖² = Σ_i (|y_i|²)² − 2 Σ_i y_iᵀ R y_i + n ‖R‖²
    sq = (y ** 2).sum(axis=1)
    b2 = (np.sum(sq ** 2) - 2.0 * np.einsum("ni,ij,nj->", y, r, y) + n * np.sum(r ** 2)) / n ** 2
    d2 = float(np.sum((r - np.eye(d)) ** 2))
    rho = 1.0 if d2 <= 0 else float(np.clip(b2 / d2, 0.0, 1.0))
    rs = (1.0 - rho) * r + rho * np.eye(d)
    return rs * np.outer(sig, sig), rho


@torch.no_grad()
def estimate_process_noise(model, windows: np.ndarray, batch: int = 2048, source: str = "") -> ProcessNoise:
    """Σ from the residuals of ``model`` on canonical raw windows [N, observed + K, D].

    Each window is encoded from its first ``observed_frames`` frames, then the decoder is
    teacher-forced on the K frames after them (:meth:`MotionGRU.process_residuals`): δ_k is exactly
    what the additive input of step k must be for the prediction to follow the data. Σ is the
    shrunk second moment of S = (δ_1 + … + δ_K) / √K, the long-run covariance (module docstring).
    """
    n_obs = model.cfg.observed_frames
    windows = np.asarray(windows, dtype=float)
    if windows.ndim != 3 or windows.shape[1] <= n_obs or windows.shape[2] != model.cfg.state_dim:
        raise ValueError(f"windows must be [N, > {n_obs}, {model.cfg.state_dim}], got {windows.shape}")
    steps = windows.shape[1] - n_obs
    m = copy.deepcopy(model).double().eval()
    sums = []
    for i in range(0, len(windows), batch):
        w = torch.as_tensor(windows[i:i + batch])
        h, x0, off, xp = m.prepare(w[:, :n_obs])
        targets = m.normalize(w[:, n_obs:]) - off[:, None]
        sums.append(m.process_residuals(h, x0, targets, xp).sum(dim=1).numpy() / np.sqrt(steps))
    cov, rho = ledoit_wolf(np.concatenate(sums))
    return ProcessNoise(cov, rho, int(len(windows)), steps, source)


@dataclass(frozen=True)
class DeltaMetric:
    """A metric on δ as its square-root factor and time profile: δ_k = (k/T)^γ L z_k, cost ‖z‖²."""

    name: str
    factor: np.ndarray  # [D, D] L, with L Lᵀ = M⁻¹
    ramp: float = 0.0  # γ

    def __post_init__(self) -> None:
        f = np.asarray(self.factor, dtype=float)
        if f.ndim != 2 or f.shape[0] != f.shape[1] or not np.all(np.isfinite(f)):
            raise ValueError(f"metric factor must be a finite square matrix, got {f.shape}")
        if np.linalg.slogdet(f)[0] == 0:
            raise ValueError("metric factor must be invertible")
        if not (np.isfinite(self.ramp) and self.ramp >= 0):
            raise ValueError(f"ramp must be a number >= 0, got {self.ramp}")

    @property
    def dim(self) -> int:
        return int(self.factor.shape[0])

    @property
    def is_identity(self) -> bool:
        return self.ramp == 0 and bool(np.array_equal(self.factor, np.eye(self.dim)))

    def with_ramp(self, ramp: float) -> DeltaMetric:
        return DeltaMetric(self.name, self.factor, float(ramp))

    def scales(self, steps: int) -> np.ndarray:
        """s_k = (k / T)^γ for k = 1..T."""
        return (np.arange(1, steps + 1) / steps) ** self.ramp

    def stacked(self, steps: int) -> np.ndarray:
        """[T, D, D]: the factor s_k L of each step."""
        return self.scales(steps)[:, None, None] * np.asarray(self.factor, dtype=float)[None]

    # -- the reparametrisation, numeric and symbolic ------------------------------------------
    def delta(self, z: np.ndarray) -> np.ndarray:
        """δ [T, D] from white z [T, D]."""
        z = np.asarray(z, dtype=float)
        return self.scales(len(z))[:, None] * (z @ np.asarray(self.factor).T)

    def whiten(self, delta: np.ndarray) -> np.ndarray:
        """z [T, D] from δ [T, D] (the inverse of :meth:`delta`)."""
        delta = np.asarray(delta, dtype=float)
        return np.linalg.solve(self.factor, (delta / self.scales(len(delta))[:, None]).T).T

    def cost(self, delta: np.ndarray) -> float:
        """Σ_k s_k⁻² δ_kᵀ M δ_k."""
        return float(np.sum(self.whiten(delta) ** 2))

    def delta_sym(self, z: ca.MX) -> ca.MX:
        """δ [D x T] from z [D x T], symbolic (columns are steps)."""
        if self.is_identity:
            return z
        steps = z.shape[1]
        return ca.mtimes(ca.sparsify(ca.DM(self.factor)), z) * ca.repmat(ca.DM(self.scales(steps)).T, self.dim, 1)

    def whiten_sym(self, delta: ca.MX) -> ca.MX:
        """z [D x T] from δ [D x T], symbolic."""
        if self.is_identity:
            return delta
        steps = delta.shape[1]
        return ca.mtimes(ca.sparsify(ca.DM(np.linalg.inv(self.factor))), delta) * ca.repmat(
            ca.DM(1.0 / self.scales(steps)).T, self.dim, 1)

    # -- constructors ------------------------------------------------------------------------------
    @classmethod
    def identity(cls, dim: int, ramp: float = 0.0) -> DeltaMetric:
        return cls("identity", np.eye(dim), ramp)

    @classmethod
    def diagonal(cls, weights: np.ndarray, ramp: float = 0.0) -> DeltaMetric:
        """M = diag(w), ``weights`` [D] positive."""
        w = np.asarray(weights, dtype=float)
        if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError("diagonal metric weights must be a vector of positive, finite numbers")
        return cls("diagonal", np.diag(1.0 / np.sqrt(w)), ramp)

    @classmethod
    def learned(cls, noise: ProcessNoise, ramp: float = 0.0) -> DeltaMetric:
        """M = Σ⁻¹ (full), L = chol(Σ)."""
        return cls("learned", np.linalg.cholesky(noise.cov), ramp)

    @classmethod
    def named(cls, name: str, dim: int, noise: ProcessNoise | None, ramp: float = 0.0) -> DeltaMetric:
        """The metric called ``name`` for a model of state dimension ``dim`` with process noise ``noise``."""
        if name not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {name!r}")
        if name == "identity":
            return cls.identity(dim, ramp)
        if noise is None:
            raise ValueError(f"the {name!r} metric needs the model's process-noise estimate; add it with "
                             "`python -m trajopt_nlp.metric MODEL --out NEW_MODEL` (or retrain)")
        if noise.dim != dim:
            raise ValueError(f"process noise has dimension {noise.dim}, the model {dim}")
        if name == "diagonal":
            return cls.diagonal(1.0 / np.diag(noise.cov), ramp)
        return cls.learned(noise, ramp)

"""Forward kinematics of a :class:`Skeleton` in torch, for the autograd reference baseline.

It mirrors :mod:`trajopt_nlp.kinematics.skeleton_fk` (tested against it) so the ``torch-lbfgs``
baseline minimises the same V as the CasADi problems, written as a PyTorch user would.
"""

from __future__ import annotations

import numpy as np
import torch

from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.kinematics.frames import resolve_frames


def _skew(w: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(w[..., 0])
    return torch.stack([torch.stack([z, -w[..., 2], w[..., 1]], -1),
                        torch.stack([w[..., 2], z, -w[..., 0]], -1),
                        torch.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, smooth at zero (Taylor series below θ² = 1e-6)."""
    t2 = (w * w).sum(-1, keepdim=True)[..., None]
    small = t2 < 1e-6
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    a = torch.where(small, 1 - t2 / 6, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24, (1 - torch.cos(t)) / t2s)
    k = _skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def _elementary(axis: str, angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(angle), torch.zeros_like(angle)
    rows = {"x": [[o, z, z], [z, c, -s], [z, s, c]],
            "y": [[c, z, s], [z, o, z], [-s, z, c]],
            "z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


class TorchSkeletonFK:
    """Positions of semantic frames (default: the right wrist) from states [..., D]."""

    def __init__(self, skeleton: Skeleton, dtype: torch.dtype = torch.float64,
                 device: torch.device | str | None = None) -> None:
        self.skeleton = skeleton
        self.layout = skeleton.layout()
        self.dtype = dtype
        self.resolution = resolve_frames(skeleton)  # the semantic frames, as for every FK

        def tensor(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)

        self._axis = {b.name: tensor(b.axis) for b in skeleton.bones}
        self._offset = {b.name: tensor(b.offset) for b in skeleton.bones}
        self._end = {b.name: tensor(np.zeros(3) if b.end_offset is None else b.end_offset) for b in skeleton.bones}

    def positions(self, states: torch.Tensor, frames: tuple[str, ...] | list[str]) -> torch.Tensor:
        """Positions [..., F, 3] of several frames, each bone's transform computed once (shared chains)."""
        cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}  # bone -> (joint position, rotation after it)

        def joint(name: str) -> tuple[torch.Tensor, torch.Tensor]:
            if name not in cache:
                b = self.skeleton.bone(name)
                if b.parent is None:
                    p_par, r_par = states[..., 0:3], rotvec_to_matrix(states[..., 3:6])
                else:
                    p_par, r_par = joint(b.parent)
                p = p_par + (r_par @ self._offset[name].unsqueeze(-1)).squeeze(-1)
                cache[name] = (p, r_par @ self._local(b, states) if b.dofs else r_par)
            return cache[name]

        out = []
        for f in frames:
            kind, name = self.resolution.ref(f)
            if kind == "joint":
                out.append(states[..., 0:3])
            elif kind == "bone":
                out.append(joint(name)[0])
            else:
                p, r = joint(name)
                out.append(p + (r @ self._end[name].unsqueeze(-1)).squeeze(-1))
        return torch.stack(out, dim=-2)

    def _local(self, b, states: torch.Tensor) -> torch.Tensor:
        """A bone's rotation in its parent's frame: C M(dofs) Cᵀ (C the ASF axis pre-rotation)."""
        v = states[..., self.layout.block(b.name).slice]
        if len(b.dofs) == 3:
            m = rotvec_to_matrix(v)
        else:
            m = _elementary(b.dofs[0], v[..., 0])
            for i in range(1, len(b.dofs)):
                m = _elementary(b.dofs[i], v[..., i]) @ m
        c = self._axis[b.name]
        return c @ m @ c.T

    def position(self, states: torch.Tensor, frame: str = "right_wrist") -> torch.Tensor:
        """Position [..., 3] of one semantic frame."""
        return self.positions(states, (frame,))[..., 0, :]

"""Forward kinematics of a :class:`Skeleton` in torch, for the autograd reference baseline.

It mirrors :mod:`trajopt_nlp.kinematics.skeleton_fk` (tested against it) so the ``torch-lbfgs``
baseline minimises the same V as the CasADi problems, written as a PyTorch user would.
"""

from __future__ import annotations

import numpy as np
import torch

from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.kinematics.frames import FRAME_SCHEMES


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

    def __init__(self, skeleton: Skeleton, dtype: torch.dtype = torch.float64) -> None:
        self.skeleton = skeleton
        self.layout = skeleton.layout()
        self.dtype = dtype
        self._axis = {b.name: torch.as_tensor(np.asarray(b.axis), dtype=dtype) for b in skeleton.bones}
        self._offset = {b.name: torch.as_tensor(np.asarray(b.offset), dtype=dtype) for b in skeleton.bones}
        self._end = {b.name: torch.as_tensor(np.zeros(3) if b.end_offset is None else np.asarray(b.end_offset),
                                             dtype=dtype) for b in skeleton.bones}

    def _chain(self, bone: str) -> list:
        chain = []
        b = self.skeleton.bone(bone)
        while True:
            chain.append(b)
            if b.parent is None:
                break
            b = self.skeleton.bone(b.parent)
        return chain[::-1]

    def position(self, states: torch.Tensor, frame: str = "right_wrist") -> torch.Tensor:
        kind, name = FRAME_SCHEMES["asf"][frame]
        t = states[..., 0:3]
        if kind == "joint":
            return t
        r = rotvec_to_matrix(states[..., 3:6])
        p = t
        for b in self._chain(name):
            p = p + (r @ self._offset[b.name].unsqueeze(-1)).squeeze(-1)
            if b.name == name and kind == "bone":
                return p
            if b.dofs:
                blk = self.layout.block(b.name)
                v = states[..., blk.slice]
                if len(b.dofs) == 3:
                    m = rotvec_to_matrix(v)
                else:
                    m = _elementary(b.dofs[0], v[..., 0])
                    for i in range(1, len(b.dofs)):
                        m = _elementary(b.dofs[i], v[..., i]) @ m
                c = self._axis[b.name]
                r = r @ (c @ m @ c.T)
        return p + (r @ self._end[name].unsqueeze(-1)).squeeze(-1)

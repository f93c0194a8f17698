"""One-file checkpoints: weights, config, normalisation, fps, state layout and skeleton.

The file is a plain ``torch.save`` dict of tensors, numbers, strings and lists, loaded with
``weights_only=True``; the kinematics can be rebuilt from it without the dataset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from trajopt_nlp.data.skeleton import Skeleton, StateLayout
from trajopt_nlp.metric import NOISE_KEY, ProcessNoise
from trajopt_nlp.model import GRUConfig, MotionGRU
from trajopt_nlp.plausibility import STATS_KEY, PlausibilityStats

FORMAT = "trajopt-nlp-gru/1"
MODEL_NAME = "hdm05_gru.pt"
#: How many names a mismatch message lists before "and N more".
LIST_LIMIT = 6


def default_model_path() -> Path:
    """The shipped model: ``$TRAJOPT_NLP_MODEL``, else ``models/`` of the source tree, else the installed copy."""
    import os

    env = os.environ.get("TRAJOPT_NLP_MODEL")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "models" / MODEL_NAME, here / "models" / MODEL_NAME):
        if cand.is_file():
            return cand
    return here.parent / "models" / MODEL_NAME


class CheckpointError(ValueError):
    """A checkpoint is unreadable, of another format, or does not match the given skeleton/layout."""


@dataclass
class Checkpoint:
    model: MotionGRU
    layout: StateLayout
    skeleton: Skeleton
    info: dict = field(default_factory=dict)
    noise: ProcessNoise | None = None  # the decoder's residual covariance (trajopt_nlp.metric)
    stats: PlausibilityStats | None = None  # training DOF ranges and speeds (trajopt_nlp.plausibility)

    @property
    def fps(self) -> float:
        return self.model.cfg.fps

    def check_layout(self, layout: StateLayout, what: str = "the given motion") -> None:
        """Raise :class:`CheckpointError` unless ``layout`` is the model's state layout."""
        if layout.to_dict() != self.layout.to_dict():
            mine, theirs = self.layout.names, layout.names
            diff = [n for n in theirs if n not in set(mine)] + [n for n in mine if n not in set(theirs)]
            shown = (", ".join(diff[:LIST_LIMIT]) + (f" and {len(diff) - LIST_LIMIT} more" if len(diff) > LIST_LIMIT
                                                       else "")) if diff else "same names, different DOF or order"
            raise CheckpointError(
                f"state layout of {what} ({len(theirs)} blocks, dim {layout.dim}) does not match the checkpoint's "
                f"({len(mine)} blocks, dim {self.layout.dim}); differing blocks: {shown}")

    def check_skeleton(self, skeleton: Skeleton, what: str = "the given skeleton") -> None:
        """Bone names, hierarchy, DOF and rest frames must match (:meth:`Skeleton.topology_difference`);
        bone lengths may differ (another subject). The error says what differs and what to do."""
        diff = self.skeleton.topology_difference(skeleton)
        if diff is None:
            try:
                self.check_layout(skeleton.layout(), what)
            except CheckpointError as e:
                raise CheckpointError(f"{e}. {self._other_skeleton_hint(skeleton)}") from None
            return
        layout = skeleton.layout()
        same_layout = layout.to_dict() == self.layout.to_dict()
        kind = "bone hierarchy" if same_layout else "state layout and bone hierarchy"
        hint = "" if same_layout else f". {self._other_skeleton_hint(skeleton)}"
        raise CheckpointError(
            f"{kind} of {what} ({len(skeleton.bones)} bones, state dim {layout.dim}) does not match the checkpoint's "
            f"skeleton ({len(self.skeleton.bones)} bones, dim {self.layout.dim}): {diff}{hint}")

    def _other_skeleton_hint(self, skeleton: Skeleton) -> str:
        """What to do when a motion's skeleton is not the model's: the naming difference when only a
        namespace prefix differs, and how to train a model on one's own skeleton."""
        from trajopt_nlp.kinematics.frames import canonical_name

        mine, theirs = self.skeleton.bone_names, skeleton.bone_names
        head = ""
        if mine != theirs and [canonical_name(n) for n in mine] == [canonical_name(n) for n in theirs]:
            pairs = [(a, b) for a, b in zip(theirs, mine, strict=True) if a != b]
            head = (f"The bones differ only in their names' namespace prefix or side suffix (e.g. {pairs[0][0]!r} "
                    f"here, {pairs[0][1]!r} in the model); rename them in the file or train on files named alike. ")
        return (f"{head}This model is for the skeleton {self.skeleton.name!r} ({len(mine)} bones, e.g. "
                f"{', '.join(mine[:4])}); for another skeleton train a model on your own data: trajopt-nlp train "
                "--data DIR --train-files 'GLOB' --out my.pt, then --model my.pt")


def save_checkpoint(path: str | Path, model: MotionGRU, skeleton: Skeleton, info: dict | None = None,
                    overwrite: bool = False, noise: ProcessNoise | None = None,
                    stats: PlausibilityStats | None = None) -> Path:
    """Write a checkpoint; refuses to overwrite an existing file unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (or --overwrite) to replace it")
    layout = skeleton.layout()
    if layout.dim != model.cfg.state_dim:
        raise CheckpointError(f"model state_dim {model.cfg.state_dim} != skeleton layout dim {layout.dim}")
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "config": model.cfg.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "fps": float(model.cfg.fps),
        "layout": layout.to_dict(),
        "skeleton": skeleton.to_dict(),
        "info": info or {},
    }
    if noise is not None:
        if noise.dim != model.cfg.state_dim:
            raise CheckpointError(f"process noise dimension {noise.dim} != model state_dim {model.cfg.state_dim}")
        payload[NOISE_KEY] = noise.to_dict()
    if stats is not None:
        if stats.dim != model.cfg.state_dim:
            raise CheckpointError(f"plausibility statistics dimension {stats.dim} != model state_dim "
                                  f"{model.cfg.state_dim}")
        payload[STATS_KEY] = stats.to_dict()
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path | None = None) -> Checkpoint:
    """Load a checkpoint (default: the shipped model) and check that its parts agree."""
    path = Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for corrupt files; its text may advise weights_only=False,
        # which would run the file's code: give the kind of error only
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint that torch.load can read safely "
                              f"({type(e).__name__}); give a .pt written by 'trajopt-nlp train'") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    try:
        cfg = GRUConfig(**payload["config"])
        layout = StateLayout.from_dict(payload["layout"])
        skeleton = Skeleton.from_dict(payload["skeleton"])
        sd = payload["state_dict"]
        model = MotionGRU(cfg, sd["mean"].numpy(), sd["std"].numpy(), sd["angular_mask"].numpy(),
                          sd["out_scale"].numpy())
        model.load_state_dict(sd)
        noise = ProcessNoise.from_dict(payload[NOISE_KEY]) if NOISE_KEY in payload else None
        stats = PlausibilityStats.from_dict(payload[STATS_KEY]) if STATS_KEY in payload else None
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: inconsistent checkpoint ({type(e).__name__}: {e})") from e
    if skeleton.layout().to_dict() != layout.to_dict() or layout.dim != cfg.state_dim:
        raise CheckpointError(f"{path}: stored skeleton, layout and model dimension disagree")
    for part in (noise, stats):
        if part is not None and part.dim != cfg.state_dim:
            raise CheckpointError(f"{path}: {type(part).__name__} of dimension {part.dim} != model state_dim "
                                  f"{cfg.state_dim}")
    if not np.array_equal(layout.angular_mask(), sd["angular_mask"].numpy()):
        raise CheckpointError(f"{path}: angular mask does not match the state layout")
    model.eval()
    return Checkpoint(model, layout, skeleton, payload.get("info", {}), noise, stats)

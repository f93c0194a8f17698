"""Motion data: skeletons, state layout, motion clips and file loaders."""

from __future__ import annotations

from pathlib import Path

from trajopt_nlp.data.errors import MotionFileError
from trajopt_nlp.data.motion import Motion, resample_states
from trajopt_nlp.data.skeleton import Bone, Skeleton, StateBlock, StateLayout

__all__ = ["Bone", "Motion", "MotionFileError", "Skeleton", "StateBlock", "StateLayout", "load_motion",
           "resample_states"]


def load_motion(path: str | Path, *, asf: str | Path | None = None, fps: float | None = None,
                **kwargs) -> Motion:
    """Load a motion file, dispatching on its extension: ``.amc`` (Acclaim, with its ASF) or ``.bvh``."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".amc":
        from trajopt_nlp.data.asf_amc import read_amc

        return read_amc(p, asf=asf, fps=fps)
    if ext == ".bvh":
        from trajopt_nlp.data.bvh import read_bvh

        return read_bvh(p, **kwargs)
    raise ValueError(f"unsupported motion format {ext!r} for {p} (supported: .amc with .asf, .bvh)")

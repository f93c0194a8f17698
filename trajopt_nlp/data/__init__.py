"""Motion data: skeletons, state layout, motion clips and file loaders."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

from trajopt_nlp.data.errors import MotionFileError
from trajopt_nlp.data.motion import Motion, check_fps, continue_states, resample_states, sample_states
from trajopt_nlp.data.skeleton import Bone, Skeleton, StateBlock, StateLayout

__all__ = ["Bone", "Motion", "MotionFileError", "Skeleton", "StateBlock", "StateLayout", "load_motion",
           "continue_states", "resample_states", "sample_states", "with_frame_map"]


def load_motion(path: str | Path, *, asf: str | Path | None = None, fps: float | None = None,
                frame_map: str | Path | Mapping | None = None, **kwargs) -> Motion:
    """Load a motion file, dispatching on its extension: ``.amc`` (Acclaim, with its ASF), ``.bvh``, or ``.hdf5`` /
    ``.h5`` (a humoro trajectory, MoGaze's ``*_human_data.hdf5``, with its human URDF: ``urdf=``, default a
    ``human.urdf`` beside it; :func:`~trajopt_nlp.data.humoro.read_humoro`).

    ``kwargs`` go to :func:`~trajopt_nlp.data.bvh.read_bvh` (``units``, ``up``, ``position_tolerance``).
    ``fps``: the file's frame rate where it does not carry one (an AMC, see
    :func:`~trajopt_nlp.data.asf_amc.read_amc`), or instead of a BVH's ``Frame Time`` (with a warning where
    they differ). ``None``: what the file says.
    ``frame_map``: a TOML frame map's path or its dict (see :mod:`trajopt_nlp.kinematics.frames`); it
    becomes the skeleton's ``frame_map`` and is checked against its bones here.
    """
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(f"{p} is a directory, not a motion file (.amc with its .asf, .bvh or .hdf5); give one "
                                "file (train and evaluate take folders: --data DIR with --train-files/--test-files)")
    ext = p.suffix.lower()
    if ext == ".amc":
        from trajopt_nlp.data.asf_amc import read_amc

        motion = read_amc(p, asf=asf, fps=fps)
    elif ext in (".hdf5", ".h5"):
        from trajopt_nlp.data.humoro import read_humoro

        motion = read_humoro(p, urdf=kwargs.get("urdf"), fps=fps)
    elif ext == ".bvh":
        from trajopt_nlp.data.bvh import read_bvh

        motion = read_bvh(p, **{k: v for k, v in kwargs.items() if k != "urdf"})
        if fps is not None:  # the user's rate over the file's Frame Time (some exporters write a wrong one)
            fps = check_fps(fps)
            if abs(fps - motion.fps) > 1e-3 * motion.fps:
                logging.getLogger(__name__).warning("%s: read at the %g Hz given, not at the file's Frame Time "
                                                    "(%g Hz)", p, fps, motion.fps)
            motion = Motion(motion.skeleton, fps, motion.states, motion.source)
    else:
        hint = {".c3d": "marker positions", ".trc": "marker positions", ".fbx": "a scene", ".npz": "an array file",
                ".csv": "a table"}.get(ext)
        raise ValueError(f"unsupported motion format {ext!r} for {p} (supported: .amc with .asf, .bvh, .hdf5 as "
                         "humoro/MoGaze writes it)"
                         + (f"; it holds {hint}: solve or retarget it to a skeleton and export BVH (your capture "
                            "software, MotionBuilder or Blender write it)" if hint else ""))
    if frame_map is None:
        return motion
    return with_frame_map(motion, frame_map)


def with_frame_map(motion: Motion, frame_map: str | Path | Mapping) -> Motion:
    """``motion`` on a copy of its skeleton carrying ``frame_map`` (a TOML path or dict), checked against it."""
    from trajopt_nlp.kinematics.frames import as_frame_map, resolve_frames

    skeleton = replace(motion.skeleton, frame_map=as_frame_map(frame_map))
    resolve_frames(skeleton)  # unknown bones in the map raise here, not at the first FK
    return Motion(skeleton, motion.fps, motion.states, motion.source)

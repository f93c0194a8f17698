"""Statistics of a model on its training data, stored in the checkpoint beside the weights.

* the process-noise covariance Σ of the δ metric (:func:`trajopt_nlp.metric.estimate_process_noise`);
* the DOF ranges and speeds of the plausibility measures (:class:`trajopt_nlp.plausibility.PlausibilityStats`).

:func:`trajopt_nlp.training.train` computes both at the end of training. For a checkpoint without them,
``python -m trajopt_nlp.stats MODEL --out NEW_MODEL`` adds them from the checkpoint's own training
clips, so nothing is re-trained and the weights are unchanged. The clips are the resolved paths of
``info["train_files"]`` (any folder, any format), or below ``--data`` by their path inside it when the
folder moved; older checkpoints that list only HDM05 file names (``info["train_clips"]``) are looked up
in the HDM05 actor folders (:func:`checkpoint_training_clips`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from trajopt_nlp.canonical import canonicalize_windows
from trajopt_nlp.dataset import (
    TEST_ACTORS,
    ClipInfo,
    WindowIndex,
    default_data_root,
    hdm05_clips,
    load_resampled,
    refuse_test_actors,
    training_reader_options,
)
from trajopt_nlp.metric import ProcessNoise, estimate_process_noise
from trajopt_nlp.plausibility import PlausibilityStats

#: Training windows the process noise Σ is estimated from (more: a seeded random choice of this many; HDM05's train
#: actors give about 9000).
MAX_NOISE_WINDOWS = 30_000


def training_statistics(model, motions: list, source: str = "") -> tuple[ProcessNoise, PlausibilityStats]:
    """Σ and the plausibility statistics of ``model`` on training ``motions`` (world frame, model fps).

    The residual windows are the training windows (observed + predicted frames), in the model's
    canonical frame (at most :data:`MAX_NOISE_WINDOWS` of them, a seeded random choice, beyond); the
    plausibility statistics use every frame.
    """
    cfg = model.cfg
    length = cfg.observed_frames + cfg.predicted_frames
    index = WindowIndex(motions, length)
    windows = canonicalize_windows(index.take(index.subset(MAX_NOISE_WINDOWS, np.random.default_rng(0))),
                                   cfg.observed_frames - 1, cfg.canonical, motions[0].skeleton.layout())
    return estimate_process_noise(model, windows, source=source), PlausibilityStats.from_motions(motions)


def _moved(path: Path, root: Path) -> Path | None:
    """The file below ``root`` whose path inside it is the longest tail of ``path`` (a moved data folder)."""
    parts = path.parts
    for k in range(len(parts) - 1, 0, -1):
        cand = root.joinpath(*parts[-k:])
        if cand.is_file():
            return cand
    return None


def checkpoint_training_clips(info: dict, data: str | Path | None = None) -> list[ClipInfo]:
    """The training clips of a checkpoint's ``info``, as :func:`trajopt_nlp.training.train` stored them.

    ``info["train_files"]`` (resolved paths) when present: each file where it was, else below ``data``
    (for an HDM05-trained model, default ``../shared/data/hdm05``) by the longest tail of its path that
    exists there. Without them (checkpoints before
    ``train_files``), the HDM05 file names of ``info["train_clips"]`` in the actor folders under
    ``data`` (default ``../shared/data/hdm05``). Raises ``FileNotFoundError`` naming missing files.
    """
    files = info.get("train_files")
    if files:
        root = data if data is not None else default_data_root() if info.get("clip_selection") == "hdm05" else None
        clips, missing = [], []
        for f in map(Path, files):
            found = f if f.is_file() else (_moved(f, Path(root)) if root is not None else None)
            if found is None:
                missing.append(f)
            else:
                clips.append(ClipInfo.of(found))
        if missing:
            hint = ("" if data is not None else "; if the data folder moved, pass --data with its new place "
                    "(each file is found there by its path inside the folder)")
            where = f" (nor below {root})" if root is not None else ""
            raise FileNotFoundError(f"{len(missing)} of the checkpoint's {len(files)} training files are "
                                    f"missing{where}, e.g. {missing[0]}{hint}")
        refuse_test_actors(clips, "the training statistics")
        return clips
    names = set(info.get("train_clips", []))
    if not names:
        raise ValueError("the checkpoint lists neither train_files nor train_clips")
    bad = sorted(n for n in names if not ClipInfo.of(n).actor)
    if bad:
        raise ValueError(f"the checkpoint lists no train_files, and {len(bad)} of its train_clips are no HDM05 "
                         f"clip names (e.g. {bad[0]}), so they cannot be looked up")
    actors = sorted({n.split("_")[1] for n in names} - set(TEST_ACTORS))
    clips = [c for c in hdm05_clips(data or default_data_root(), actors) if c.path.name in names]
    if len(clips) != len(names):
        raise FileNotFoundError(f"found {len(clips)} of the checkpoint's {len(names)} training clips under "
                                f"{data or default_data_root()}")
    return clips


def main(argv: list[str] | None = None) -> int:
    from trajopt_nlp.checkpoint import load_checkpoint, save_checkpoint

    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.stats",
                                description="add the training statistics (δ metric, plausibility) to a checkpoint")
    p.add_argument("model", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the new checkpoint (the input is never modified)")
    p.add_argument("--data", type=Path, default=None,
                   help="where the training data is now, if it moved (files are found by their path inside it); "
                        "for an older checkpoint without train_files, the HDM05 root (default "
                        "../shared/data/hdm05)")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    if args.out.resolve() == args.model.resolve():
        raise SystemExit("--out must differ from the input checkpoint")
    ck = load_checkpoint(args.model)
    try:
        clips = checkpoint_training_clips(ck.info, args.data)
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"{args.model}: {e}") from None
    with training_reader_options(ck.info.get("train_config", {})):  # as the training read them
        motions = load_resampled(clips, ck.fps, phases=True, frame_map=ck.skeleton.frame_map)
    noise, stats = training_statistics(ck.model, motions, f"{len(clips)} training clips of {args.model.name}, "
                                                          "every decimation phase")
    path = save_checkpoint(args.out, ck.model, ck.skeleton, ck.info, overwrite=args.overwrite, noise=noise,
                           stats=stats)
    sd = np.sqrt(np.diag(noise.cov))
    print(f"wrote {path}: Σ from {noise.n_samples} windows of {noise.steps} steps, shrinkage {noise.shrinkage:.4f}, "
          f"long-run residual sd (network units) median {np.median(sd):.4f}, max {sd.max():.4f}; "
          f"DOF ranges from {stats.n_frames} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Statistics of a model on its training data, stored in the checkpoint beside the weights.

* the process-noise covariance Σ of the δ metric (:func:`trajopt_nlp.metric.estimate_process_noise`);
* the DOF ranges and speeds of the plausibility measures (:class:`trajopt_nlp.plausibility.PlausibilityStats`).

:func:`trajopt_nlp.training.train` computes both at the end of training. For a checkpoint without them,
``python -m trajopt_nlp.stats MODEL --out NEW_MODEL`` adds them from the checkpoint's own training
clips (``info["train_clips"]``), so nothing is re-trained and the weights are unchanged.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from trajopt_nlp.canonical import canonicalize_windows
from trajopt_nlp.dataset import TEST_ACTORS, default_data_root, hdm05_clips, load_resampled, sliding_windows
from trajopt_nlp.metric import ProcessNoise, estimate_process_noise
from trajopt_nlp.plausibility import PlausibilityStats


def training_statistics(model, motions: list, source: str = "") -> tuple[ProcessNoise, PlausibilityStats]:
    """Σ and the plausibility statistics of ``model`` on training ``motions`` (world frame, model fps).

    The residual windows are the training windows (observed + predicted frames), in the model's
    canonical frame; the statistics use every frame.
    """
    cfg = model.cfg
    length = cfg.observed_frames + cfg.predicted_frames
    windows = canonicalize_windows(sliding_windows(motions, length), cfg.observed_frames - 1, cfg.canonical)
    return estimate_process_noise(model, windows, source=source), PlausibilityStats.from_motions(motions)


def main(argv: list[str] | None = None) -> int:
    from trajopt_nlp.checkpoint import load_checkpoint, save_checkpoint

    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.stats",
                                description="add the training statistics (δ metric, plausibility) to a checkpoint")
    p.add_argument("model", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the new checkpoint (the input is never modified)")
    p.add_argument("--data", type=Path, default=None, help="HDM05 root (default ../shared/data/hdm05)")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    if args.out.resolve() == args.model.resolve():
        raise SystemExit("--out must differ from the input checkpoint")
    ck = load_checkpoint(args.model)
    names = set(ck.info.get("train_clips", []))
    if not names:
        raise SystemExit(f"{args.model}: the checkpoint lists no train_clips")
    actors = sorted({n.split("_")[1] for n in names} - set(TEST_ACTORS))
    clips = [c for c in hdm05_clips(args.data or default_data_root(), actors) if c.path.name in names]
    if len(clips) != len(names):
        raise SystemExit(f"found {len(clips)} of the checkpoint's {len(names)} training clips")
    motions = load_resampled(clips, ck.fps, phases=True)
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

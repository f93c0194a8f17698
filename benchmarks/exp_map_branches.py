"""How much the GRU's prediction depends on which exp-map represents a joint's rotation, on the train actors.

A rotation θ·n is also (θ − 2π)·n. Every window of the train actors' clips (bd, bk, dg, train and validation
clips, at the model's rate, one window a second) gets one joint, drawn at random among those between 0.3 and
π − 0.6 rad in all of its frames, rewritten as (|r| − 2π) r/|r|: the same rotations, as a clip continued past
a half turn carries them. The GRU's own prediction of the rewritten window is compared with the original's,
with the vectors as given (what the model did before ``canonical.shorter_rotvecs``) and as the library now
reads them. Also counts how often the training clips themselves have a joint past the threshold. Writes JSON
and markdown:

    python -m benchmarks.exp_map_branches   # benchmarks/results/exp_map_branches.json and .md
"""

from __future__ import annotations

import os

SEED = 0
STRIDE_S = 1.0


def run() -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np
    import torch

    from trajopt_nlp.canonical import LONG_ROTVEC_RAD
    from trajopt_nlp.dataset import TRAIN_ACTORS, default_data_root, load_resampled, training_clips
    from trajopt_nlp.evaluate import gru_batch, horizon_frames, key_joint_positions
    from trajopt_nlp.predictor import Predictor

    torch.set_num_threads(1)
    pred = Predictor.load()
    ck = pred.ck
    n_obs, steps = ck.model.cfg.observed_frames, int(round(pred.fps))
    train, val = training_clips(default_data_root())
    motions = load_resampled(train + val, pred.fps)
    joints = [b for b in ck.layout.blocks if b.kind == "rotvec" and not b.name.startswith("base")]
    norms = np.concatenate([np.linalg.norm(m.states[:, b.slice], axis=1) for m in motions for b in joints])

    rng = np.random.default_rng(SEED)
    wins, skeletons, rewritten = [], [], []
    stride = int(round(STRIDE_S * pred.fps))
    for m in motions:
        for s in range(0, len(m.states) - n_obs - steps + 1, stride):
            w = m.states[s:s + n_obs]
            n = {b.name: np.linalg.norm(w[:, b.slice], axis=1) for b in joints}
            ok = [b for b in joints if n[b.name].min() > 0.3 and n[b.name].max() < np.pi - 0.6]
            b = ok[rng.integers(len(ok))]
            r = w[:, b.slice]
            long = w.copy()
            long[:, b.slice] = r - 2 * np.pi * r / np.linalg.norm(r, axis=1, keepdims=True)
            wins.append((w, long))
            skeletons.append(m.skeleton)
            rewritten.append(b.name)
    obs = np.stack([w for w, _ in wins])
    longer = np.stack([lg for _, lg in wins])
    original = ck.model.predict_world(obs, steps)
    as_given = ck.model.predict_world(longer, steps)
    as_read = gru_batch(ck, longer, steps)

    def largest(a: np.ndarray, b: np.ndarray, sk) -> np.ndarray:  # per step: the key joint that moved most
        return np.linalg.norm(key_joint_positions(sk, a) - key_joint_positions(sk, b), axis=-1).max(axis=-1)

    given = np.stack([largest(a, b, sk) for a, b, sk in zip(original, as_given, skeletons, strict=True)])
    read = np.stack([largest(a, b, sk) for a, b, sk in zip(original, as_read, skeletons, strict=True)])
    hf = horizon_frames(pred.fps)
    return {"windows": len(wins), "clips": len(motions), "actors": list(TRAIN_ACTORS), "fps": pred.fps,
            "seed": SEED, "threshold_rad": LONG_ROTVEC_RAD, "horizons_ms": [round(1000 * f / pred.fps) for f in hf],
            "as_given_median_m": [float(np.median(given[:, f - 1])) for f in hf],
            "as_given_p90_m": [float(np.percentile(given[:, f - 1], 90)) for f in hf],
            "as_given_max_m": [float(given[:, f - 1].max()) for f in hf],
            "as_read_max_m": float(read.max()),
            "rewritten_joints": sorted(set(rewritten)),
            "training_joint_frames": int(norms.size),
            "training_longer_than_threshold": int((norms > LONG_ROTVEC_RAD).sum()),
            "training_longer_than_pi": int((norms > np.pi).sum()), "training_longest_rad": float(norms.max())}


def markdown(out: dict) -> str:
    hs = out["horizons_ms"]
    lines = ["# The GRU and a joint's other exp-map, on the train actors' windows", "",
             f"{out['windows']} windows of {out['clips']} clips of the train actors ({', '.join(out['actors'])}) at "
             f"{out['fps']:g} Hz, one a second; in each, one joint (seed {out['seed']}) rewritten as (|r| − 2π) r/|r|, "
             "the same rotations. The largest key-joint distance (m) between the GRU's prediction of the rewritten "
             "window and of the original:", "",
             "| vectors | " + " | ".join(f"{h} ms" for h in hs) + " |", "| --- |" + " --- |" * len(hs),
             "| as given, median | " + " | ".join(f"{v:.3f}" for v in out["as_given_median_m"]) + " |",
             "| as given, p90 | " + " | ".join(f"{v:.3f}" for v in out["as_given_p90_m"]) + " |",
             "| as given, max | " + " | ".join(f"{v:.3f}" for v in out["as_given_max_m"]) + " |",
             f"| as read (`canonical.shorter_rotvecs`), max over all steps | {out['as_read_max_m']:.1e} |"
             + " |" * (len(hs) - 1), "",
             f"In those clips {out['training_longer_than_threshold']} of {out['training_joint_frames']} joint frames "
             f"are longer than the threshold, {out['threshold_rad']:.2f} rad ({out['training_longer_than_pi']} longer "
             f"than π; the longest {out['training_longest_rad']:.2f} rad).", "",
             "Command: `python -m benchmarks.exp_map_branches`."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from benchmarks._results import results_main

    return results_main(argv, __doc__, "exp_map_branches", run, markdown)


if __name__ == "__main__":
    raise SystemExit(main())

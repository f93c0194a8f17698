"""Goal inference on a stream: :class:`trajopt_nlp.online.OnlineGoalSet` against a cold goal set per frame.

A robot re-infers which of a few objects a person reaches for on every frame. This replays the train actors'
reach windows (bd, bk, dg; nothing is chosen on it) frame by frame with their 4 evaluation candidates (the true
goal and the three rotated distractors, :func:`trajopt_nlp.goal_inference.window_candidates`), each update
predicting one second ahead: the observed second, then the frames up to the arrival. Each full-window update is
timed, warm-started (the stream) and cold (``predict_goal_set`` on the same window), and the two compared. One
thread. Writes JSON and markdown:

    python -m benchmarks.online_goal_set   # benchmarks/results/online_goal_set.json and .md
"""

from __future__ import annotations

import logging
import os
import time


def run() -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np
    import torch

    from trajopt_nlp.dataset import TRAIN_ACTORS, default_data_root
    from trajopt_nlp.goal_inference import predict_goal_set, window_candidates
    from trajopt_nlp.online import OnlineGoalSet
    from trajopt_nlp.predictor import Predictor
    from trajopt_nlp.reaching import reaches, reaching_windows

    torch.set_num_threads(1)
    logging.getLogger("trajopt_nlp").setLevel(logging.ERROR)  # per-window warnings (short windows, the floor)
    pred = Predictor.load()
    root = default_data_root()
    windows = reaching_windows(root, pred.fps, shifted=False, reach_list=reaches(root, TRAIN_ACTORS))
    full = pred.model.cfg.observed_frames
    rows = []
    for w in windows:
        goals = window_candidates(w)
        frames = np.concatenate([w.observed, w.truth[:-1]])
        stream = OnlineGoalSet(pred, goals, skeleton=w.skeleton)
        for k, f in enumerate(frames, start=1):
            t = time.perf_counter()
            gs = stream.update(f)
            warm_s = time.perf_counter() - t
            if k < full:
                continue
            t = time.perf_counter()
            ref = predict_goal_set(pred, frames[k - full:k], goals, skeleton=w.skeleton)
            cold_s = time.perf_counter() - t
            def dev(a, b) -> float:  # the largest key-joint distance (m) between two predictions
                return max(float(np.linalg.norm(a.key_joints[j] - b.key_joints[j], axis=1).max()) for j in a.key_joints)

            devs = [dev(a, b) for a, b in zip(gs.predictions, ref.predictions, strict=True)]
            rows.append({"window": w.name, "frame": k, "warm_ms": 1e3 * warm_s, "cold_ms": 1e3 * cold_s,
                         "warm_iterations": sum(p.iterations for p in gs.predictions),
                         "cold_iterations": sum(p.iterations for p in ref.predictions),
                         "max_key_joint_dev_mm": 1e3 * max(devs), "best_key_joint_dev_mm": 1e3 * devs[ref.best_index],
                         "max_probability_diff": float(np.abs(gs.probabilities - ref.probabilities).max()),
                         "same_best": gs.best_index == ref.best_index,
                         "solved": all(p.status == "solved" for p in gs.predictions)})

    def stat(key: str) -> dict:
        v = np.array([r[key] for r in rows], dtype=float)
        return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max()),
                "mean": float(v.mean())}

    return {"windows": len(windows), "updates": len(rows), "candidates": 4, "actors": list(TRAIN_ACTORS),
            "horizon_s": 1.0, "warm_ms": stat("warm_ms"), "cold_ms": stat("cold_ms"),
            "warm_iterations": stat("warm_iterations"), "cold_iterations": stat("cold_iterations"),
            "max_key_joint_dev_mm": stat("max_key_joint_dev_mm")["max"],
            "best_key_joint_dev_mm": stat("best_key_joint_dev_mm")["max"],
            "updates_any_dev_over_1mm": sum(r["max_key_joint_dev_mm"] > 1.0 for r in rows),
            "max_probability_diff": stat("max_probability_diff")["max"],
            "same_best": sum(r["same_best"] for r in rows), "all_solved": sum(r["solved"] for r in rows),
            "rows": rows}


def markdown(out: dict) -> str:
    w, c = out["warm_ms"], out["cold_ms"]
    return "\n".join([
        f"# Goal inference on a stream: {out['updates']} updates of {out['windows']} train-actor reach windows, "
        f"{out['candidates']} candidates each", "",
        "| per update (all candidates) | median ms | p90 ms | iterations (mean, all candidates) |",
        "| --- | --- | --- | --- |",
        f"| `OnlineGoalSet`, warm-started | {w['median']:.1f} | {w['p90']:.1f} | "
        f"{out['warm_iterations']['mean']:.1f} |",
        f"| `predict_goal_set`, cold, same window | {c['median']:.1f} | {c['p90']:.1f} | "
        f"{out['cold_iterations']['mean']:.1f} |", "",
        f"Warm against cold, the most probable goal's prediction: at most {out['best_key_joint_dev_mm']:.2f} mm "
        f"apart (key joints); the same most probable goal in {out['same_best']} of {out['updates']} updates; the "
        f"largest probability difference {out['max_probability_diff']:.2g}. Over all candidates the warm and the "
        f"cold solve end more than 1 mm apart in {out['updates_any_dev_over_1mm']} updates (at most "
        f"{out['max_key_joint_dev_mm']:.0f} mm): a far candidate (behind the person) has more than one local "
        "optimum, and the stream keeps the one it was in. Every candidate solved in "
        f"{out['all_solved']} updates. "
        f"Each update predicts {out['horizon_s']:g} s ahead; one thread. Command: "
        "`python -m benchmarks.online_goal_set`.", ""])


def main(argv: list[str] | None = None) -> int:
    from benchmarks._results import results_main

    return results_main(argv, __doc__, "online_goal_set", run, markdown)


if __name__ == "__main__":
    raise SystemExit(main())

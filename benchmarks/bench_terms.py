"""Stage terms on real clips: the README's API example (a sphere near the hand's path, with joint limits)
on train-actor reaches, solved by the default solver for terms (``newton``, augmented Lagrangian).

Train actors only (this measures a solver, nothing is chosen on it). Writes JSON and markdown:

    python -m benchmarks.bench_terms --json benchmarks/results/terms.json --markdown benchmarks/results/terms.md
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def run(clips: int, data: Path | None) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np
    import torch

    import trajopt_nlp as tn
    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.predictor import Predictor
    from trajopt_nlp.terms import Obstacle

    torch.set_num_threads(1)
    root = Path(data or default_data_root())
    files = [f for cls in ("grabHighR", "depositFloorR")  # the two reach classes, the first clips of each
             for f in sorted((root / "bd").glob(f"HDM_bd_{cls}_*_120.amc"))[:(clips + 1) // 2]][:clips]
    if not files:
        raise FileNotFoundError(f"no HDM05 bd reach clips under {root}")
    pred = Predictor.load()
    rows = []
    for f in files:
        obs = tn.load_motion(f).resample(pred.fps).window(0, int(round(pred.fps)))
        hand = pred.predict(obs).key_joints["right_wrist"][-1]  # as in the README: where the GRU's wrist ends
        goal = hand + np.array([0.2, 0.0, 0.1])
        sphere = Obstacle("sphere", (*(hand + np.array([0.1, 0.0, 0.05])), 0.05))
        t = time.perf_counter()
        r = pred.predict(obs, goal=goal, obstacles=[sphere], joint_limits=True)
        rows.append({"clip": f.name, "wall_s": time.perf_counter() - t, "status": r.status, "iterations": r.iterations,
                     "goal_error_m": r.goal_error, "min_distance_m": r.extra["obstacles"]["min_distance_m"],
                     "margin_m": r.extra["obstacles"]["margin_m"],
                     "limit_violation_rad": r.extra["joint_limits"]["max_violation"], "message": r.message})
        print(f"{f.name}: {rows[-1]['wall_s']:.1f} s, {r.status}, {r.iterations} iterations", flush=True)
    walls = [r["wall_s"] for r in rows]
    return {"solver": "newton", "clips": len(rows), "median_s": float(np.median(walls)), "total_s": float(sum(walls)),
            "solved": sum(r["status"] == "solved" for r in rows), "rows": rows}


def markdown(res: dict) -> str:
    lines = ["# Stage terms on train-actor reaches", "",
             "The README's API example: a 5 cm sphere 0.1 m beside where the GRU's wrist ends, joint limits, and the "
             "goal 0.2 m ahead and 0.1 m up of that point; the default solver for terms "
             f"(`{res['solver']}`), one thread. `python -m benchmarks.bench_terms`.", "",
             "| clip | s | status | iterations | goal error (mm) | obstacle distance (cm, margin 5) | "
             "limit violation (rad) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in res["rows"]:
        lines.append(f"| {r['clip']} | {r['wall_s']:.1f} | {r['status']} | {r['iterations']} | "
                     f"{1e3 * r['goal_error_m']:.2f} | {100 * r['min_distance_m']:.2f} | "
                     f"{r['limit_violation_rad']:.1e} |")
    lines += ["", f"Median {res['median_s']:.1f} s, total {res['total_s']:.1f} s, solved {res['solved']} of "
                  f"{res['clips']}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clips", type=int, default=6)
    p.add_argument("--data", type=Path, default=None, help="the HDM05 folder (default: ../shared/data/hdm05)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--markdown", type=Path, default=None)
    args = p.parse_args(argv)
    res = run(args.clips, args.data)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    if args.markdown:
        args.markdown.write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

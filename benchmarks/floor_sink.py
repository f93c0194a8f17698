"""How far the predicted ankles sink below the floor the observed window shows, on the train actors' reaches.

The goal-only problem knows no floor: pulling the hand to a goal can pull the body down with it. This
measures it with the shipped model and the true goal of every reach window of the train actors (bd, bk,
dg; nothing is chosen on it), for the goal-conditioned prediction, the GRU alone and the ground truth.
"Sink" is the lowest observed ankle minus the lowest predicted one (positive: below). Writes JSON and
markdown:

    python -m benchmarks.floor_sink   # benchmarks/results/floor_sink.json and .md
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

ANKLES = ("left_ankle", "right_ankle")
THRESHOLDS_M = (0.05, 0.10)


def run() -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np

    from trajopt_nlp.dataset import TRAIN_ACTORS, default_data_root
    from trajopt_nlp.predictor import SINK_WARN_M, Predictor
    from trajopt_nlp.reaching import reaches, reaching_windows

    logging.getLogger("trajopt_nlp.predictor").setLevel(logging.ERROR)  # the warning this measures, per window
    pred = Predictor.load()
    root = default_data_root()
    windows = reaching_windows(root, reach_list=reaches(root, TRAIN_ACTORS))

    def lowest(kj: dict) -> float:
        return float(min(kj[f][:, 2].min() for f in ANKLES))

    rows = []
    for w in windows:
        res = pred.predict(w.observed, goal=w.goal, skeleton=w.skeleton)
        floor = lowest(pred.key_joint_positions(w.skeleton, w.observed))
        rows.append({"clip": w.path.name, "class": w.motion_class, "status": res.status,
                     "ours_m": floor - lowest(res.key_joints), "gru_m": floor - lowest(res.gru_key_joints),
                     "truth_m": floor - lowest(pred.key_joint_positions(w.skeleton, w.truth)),
                     "warned": any("below the floor (the lowest ankle" in x for x in res.extra.get("warnings", []))})
    summary = {}
    for key in ("ours_m", "gru_m", "truth_m"):
        v = np.array([r[key] for r in rows])
        summary[key] = {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max()),
                        **{f"over_{int(100 * t)}cm": int((v > t).sum()) for t in THRESHOLDS_M}}
    return {"windows": len(rows), "actors": list(TRAIN_ACTORS), "warn_above_m": SINK_WARN_M,
            "warned": sum(r["warned"] for r in rows), "summary": summary, "rows": rows}


def markdown(out: dict) -> str:
    lines = [f"# Ankles below the observed floor, {out['windows']} train-actor reach windows (true goal)", "",
             "| prediction | median cm | p90 cm | max cm | > 5 cm | > 10 cm |", "| --- | --- | --- | --- | --- | --- |"]
    for key, name in (("ours_m", "goal-conditioned"), ("gru_m", "GRU alone"), ("truth_m", "ground truth")):
        s = out["summary"][key]
        lines.append(f"| {name} | {100 * s['median']:.1f} | {100 * s['p90']:.1f} | {100 * s['max']:.1f} | "
                     f"{s['over_5cm']} | {s['over_10cm']} |")
    lines += ["", f"The predictor warned (ankles more than {100 * out['warn_above_m']:.0f} cm below) on "
              f"{out['warned']} of {out['windows']} windows. Command: `python -m benchmarks.floor_sink`."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/floor_sink.json"))
    p.add_argument("--markdown", type=Path, default=Path("benchmarks/results/floor_sink.md"))
    args = p.parse_args(argv)
    out = run()
    args.json.write_text(json.dumps(out, indent=1))
    args.markdown.write_text(markdown(out))
    print(markdown(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

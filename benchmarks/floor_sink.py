"""How far the predicted ankles sink below the floor, with and without the floor term, on the train actors' reaches.

The goal-only problem knows no floor: pulling the hand to a goal can pull the body down with it. This
measures it with the shipped model and the true goal of every reach window of the train actors (bd, bk,
dg; the floor term's 2 cm slack, :data:`trajopt_nlp.terms.DEFAULT_FLOOR_SLACK`, is read off its ground-truth
row, nothing else is chosen on it), each solved as Table I solves it (the window's own horizon and hand), for
the goal-conditioned prediction, the same with the floor term (:class:`trajopt_nlp.terms.Floor`, its
default solver), the GRU alone and the ground truth. "Sink" is the lowest observed ankle minus the lowest
predicted one (positive: below). The body and wrist errors per horizon are Table I's
(:func:`trajopt_nlp.evaluate.evaluate_reaching`). Writes JSON and markdown:

    python -m benchmarks.floor_sink   # benchmarks/results/floor_sink.json and .md
"""

from __future__ import annotations

import logging
import os
import time

THRESHOLDS_M = (0.05, 0.10)
ROWS = (("ours_m", "goal-conditioned"), ("floor_m", "goal-conditioned, floor term"), ("gru_m", "GRU alone"),
        ("truth_m", "ground truth"))


def run() -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np
    import torch

    from trajopt_nlp.dataset import TRAIN_ACTORS, default_data_root
    from trajopt_nlp.evaluate import evaluate_reaching
    from trajopt_nlp.predictor import SINK_WARN_M, Predictor
    from trajopt_nlp.reaching import reaches, reaching_windows
    from trajopt_nlp.terms import DEFAULT_FLOOR_SLACK, Floor

    torch.set_num_threads(1)
    logging.getLogger("trajopt_nlp.predictor").setLevel(logging.ERROR)  # the warning this measures, per window
    pred = Predictor.load()
    root = default_data_root()
    windows = reaching_windows(root, pred.fps, reach_list=reaches(root, TRAIN_ACTORS))

    rows, states = [], {"gru": [], "ours": [], "ours_floor": []}
    for w in windows:
        kw = {"goal": w.goal, "skeleton": w.skeleton, "horizon_s": w.predicted_s, "frame": w.hand_frame}
        t = time.perf_counter()
        res = pred.predict(w.observed, **kw)
        ours_s = time.perf_counter() - t
        t = time.perf_counter()
        fl = pred.predict(w.observed, **kw, terms=[Floor()])
        floor_s = time.perf_counter() - t
        floor = pred.floor_height(w.skeleton, w.observed)  # the lowest observed ankle
        for k, v in (("gru", res.gru_states), ("ours", res.states), ("ours_floor", fl.states)):
            states[k].append(v)
        rows.append({"clip": w.path.name, "class": w.motion_class, "status": res.status, "floor_status": fl.status,
                     "ours_s": ours_s, "floor_s": floor_s, "floor_goal_error_m": fl.goal_error,
                     **{k: floor - pred.floor_height(w.skeleton, v) for k, v in
                        (("ours_m", res.states), ("floor_m", fl.states), ("gru_m", res.gru_states),
                         ("truth_m", w.truth))},
                     "warned": any("below the floor (the lowest ankle" in x for x in res.extra.get("warnings", []))})
    summary = {}
    for key, _ in ROWS:
        v = np.array([r[key] for r in rows])
        summary[key] = {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max()),
                        **{f"over_{int(100 * t)}cm": int((v > t).sum()) for t in THRESHOLDS_M}}
    errors = evaluate_reaching(windows, states, pred.fps)
    return {"windows": len(rows), "actors": list(TRAIN_ACTORS), "warn_above_m": SINK_WARN_M,
            "floor_slack_m": DEFAULT_FLOOR_SLACK, "warned": sum(r["warned"] for r in rows),
            "floor_solved": sum(r["floor_status"] == "solved" for r in rows),
            "floor_median_s": float(np.median([r["floor_s"] for r in rows])),
            "ours_median_s": float(np.median([r["ours_s"] for r in rows])),
            "floor_max_goal_error_m": float(max(r["floor_goal_error_m"] for r in rows)),
            "summary": summary, "horizons_ms": errors["horizons_ms"], "n_per_horizon": errors["n_per_horizon"],
            "body": errors["body"], "wrist": errors["wrist"], "rows": rows}


def markdown(out: dict) -> str:
    lines = [f"# Ankles below the observed floor, {out['windows']} train-actor reach windows (true goal)", "",
             "| prediction | median cm | p90 cm | max cm | > 5 cm | > 10 cm |", "| --- | --- | --- | --- | --- | --- |"]
    for key, name in ROWS:
        s = out["summary"][key]
        lines.append(f"| {name} | {100 * s['median']:.1f} | {100 * s['p90']:.1f} | {100 * s['max']:.1f} | "
                     f"{s['over_5cm']} | {s['over_10cm']} |")
    lines += ["", f"The predictor warned (ankles more than {100 * out['warn_above_m']:.0f} cm below) on "
              f"{out['warned']} of {out['windows']} goal-conditioned windows. The floor term "
              f"(`terms=[Floor()]`, `--floor`: no ankle more than {100 * out['floor_slack_m']:g} cm below the lowest "
              f"observed ankle) solved {out['floor_solved']} of {out['windows']}, median "
              f"{out['floor_median_s']:.2f} s per prediction (without it {1e3 * out['ours_median_s']:.0f} ms), "
              f"largest goal error {1e3 * out['floor_max_goal_error_m']:.1f} mm.", ""]
    hs = out["horizons_ms"]
    names = {"gru": "GRU alone", "ours": "goal-conditioned", "ours_floor": "goal-conditioned, floor term"}
    for table, title in (("body", "Body error (m, mean over the key joints)"), ("wrist", "Wrist error (m)")):
        lines += [f"## {title}", "", "| prediction | " + " | ".join(f"{h} ms" for h in hs) + " |",
                  "| --- |" + " --- |" * len(hs)]
        lines += [f"| {names[k]} | " + " | ".join("–" if v is None else f"{v:.3f}" for v in out[table][k]) + " |"
                  for k in names]
        lines.append("")
    lines += [f"Windows per horizon: {', '.join(map(str, out['n_per_horizon']))}. "
              "Command: `python -m benchmarks.floor_sink`."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from benchmarks._results import results_main

    return results_main(argv, __doc__, "floor_sink", run, markdown)


if __name__ == "__main__":
    raise SystemExit(main())

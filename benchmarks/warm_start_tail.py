"""How close must a warm start be for the practical stop to be cheap? (train actors only)

``python benchmarks/warm_start_tail.py`` writes ``benchmarks/results/warm_start_tail.{json,md}``: on
seeded train-actor windows (:func:`trajopt_nlp.solver_selection.train_windows`, goal = the true right
wrist 1 s ahead), the default solver with the practical stop is started at w0 = (1 − a) w* for
a = 1 (cold, δ = 0), 0.5, 0.2, 0.1, 0.05, 0.02, with w* the tol-1e-9 optimum (Newton), and its
Jacobian evaluations and forward sweeps are counted. If even a start 98 % of the way there needs
several evaluations, the cost is the tail of the linear convergence, not the distance: a better
initial guess alone (learned, or from the last update) cannot bring a prediction to 4–5 evaluations.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

FRACTIONS = (1.0, 0.5, 0.2, 0.1, 0.05, 0.02)


def main(argv: list[str] | None = None) -> int:
    import torch

    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import key_joint_positions
    from trajopt_nlp.predictor import DEFAULT_SOLVER, Predictor
    from trajopt_nlp.solver_selection import train_windows

    p = argparse.ArgumentParser(prog="python benchmarks/warm_start_tail.py", description=__doc__.splitlines()[0])
    p.add_argument("--windows", type=int, default=40)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/warm_start_tail.json"))
    p.add_argument("--markdown", type=Path, default=Path("benchmarks/results/warm_start_tail.md"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    pred = Predictor.load()
    k = int(round(pred.fps))
    rows = []
    for m, s in train_windows(default_data_root(), pred.fps, args.windows, args.seed):
        obs, goal = m.states[s:s + k], key_joint_positions(m.skeleton, m.states[s + 2 * k - 1:s + 2 * k])[0, 1]
        _, ref, prm = pred.prepare(obs, goal, m.skeleton, solver="newton", tol=1e-9, stop="strict")
        w_star = ref.solver.solve(prm).w
        solver = pred.prepare(obs, goal, m.skeleton, solver=DEFAULT_SOLVER, tol=1e-6, stop="practical").task.solver
        row = {}
        for a in FRACTIONS:
            res = solver.solve(prm, (1 - a) * w_star)
            row[f"{a:g}"] = {"evaluations": res.extra["evaluations"], "forward": res.extra["forward_evaluations"],
                             "status": res.status}
        rows.append(row)
    summary = {f"{a:g}": {"evaluations_mean": float(np.mean([r[f"{a:g}"]["evaluations"] for r in rows])),
                          "forward_mean": float(np.mean([r[f"{a:g}"]["forward"] for r in rows])),
                          "not_solved": int(sum(r[f"{a:g}"]["status"] != "solved" for r in rows))}
               for a in FRACTIONS}
    out = {"actors": "train (bd, bk, dg)", "windows": len(rows), "seed": args.seed, "solver": DEFAULT_SOLVER,
           "stop": "practical", "summary": summary, "per_window": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    lines = [f"# Warm starts at (1 − a) w*: evaluations of the practical stop ({len(rows)} train-actor windows, "
             f"{DEFAULT_SOLVER})", "",
             "| a (share of the way left) | Jacobian evaluations (mean) | forward sweeps (mean) | not solved |",
             "| --- | --- | --- | --- |"]
    lines += [f"| {a} | {v['evaluations_mean']:.2f} | {v['forward_mean']:.2f} | {v['not_solved']} |"
              for a, v in summary.items()]
    lines += ["", "a = 1 is the cold start (δ = 0); w* is the tol-1e-9 optimum (Newton).", ""]
    args.markdown.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

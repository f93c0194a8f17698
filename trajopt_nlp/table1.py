"""The paper's Table I and Figure 3 on HDM05 reaching windows, plus the ablations the paper lacks.

``trajopt-nlp evaluate --set reaching --json ... --markdown ... [--figure ...]`` runs, on the test
actors only: zerovel, constvel, gru, ours (GRU + trajectory optimisation with the default solver
and λ), interp and minjerk; then the ablation rows ours_lam_<λ> (λ sweep), ours_hard (hard goal
constraint) and ours_<solver> (the other solvers, same λ). λ itself is chosen by
:func:`select_lambda` on reaching windows of the *train* actors (never on mm/tr).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from trajopt_nlp.checkpoint import Checkpoint, load_checkpoint
from trajopt_nlp.dataset import TRAIN_ACTORS, default_data_root
from trajopt_nlp.evaluate import evaluate_reaching, markdown_reaching, reaching_rows, write_results

LAMBDA_GRID = (10.0, 100.0, 1000.0, 10000.0)
ABLATION_SOLVERS = ("newton", "scipy-lbfgsb")  # exact-Hessian IPOPT: see benchmarks/bench_solvers.py EXCLUDED


def ours_row(pred, lam: float, solver: str, constraint: str = "penalty", log: list | None = None):
    """A row callable: the goal-conditioned prediction of one reaching window."""
    def row(w) -> np.ndarray:
        r = pred.predict(w.observed, goal=w.goal, skeleton=w.skeleton, horizon_s=w.predicted_s, lam=lam,
                         solver=solver, constraint=constraint)
        if log is not None:
            log.append({"window": w.name, "status": r.status, "goal_error_m": r.goal_error,
                        "iterations": r.iterations, "ms": 1e3 * r.wall_time_s})
        return r.states
    return row


#: A λ must bring every train reach this close to its goal (a tenth of the predictor's goal tolerance).
LAMBDA_GOAL_MARGIN = 1e-3  # m


def select_lambda(pred, data_root, grid=LAMBDA_GRID, solver: str = "gauss-newton") -> dict:
    """The smallest λ (the prediction closest to the GRU's) that brings *every* reaching window of the
    train actors within :data:`LAMBDA_GOAL_MARGIN` of its goal; fallback: the lowest worst-case goal
    error. The mean body error over the horizons is reported for each λ too."""
    from trajopt_nlp.reaching import reaches, reaching_windows

    wins = reaching_windows(data_root, pred.fps, shifted=False, reach_list=reaches(data_root, TRAIN_ACTORS))
    logs: dict[float, list] = {lam: [] for lam in grid}
    rows = {f"lam_{lam:g}": ours_row(pred, lam, solver, log=logs[lam]) for lam in grid}
    res = evaluate_reaching(wins, rows)
    table = {}
    for lam in grid:
        name = f"lam_{lam:g}"
        body = [v for v in res["body"][name] if v is not None]
        wrist_end = [v for v in res["wrist"][name] if v is not None][-1]
        table[lam] = {"body_mean": float(np.mean(body)), "wrist_end": float(wrist_end),
                      "goal_error_max": float(max(e["goal_error_m"] for e in logs[lam]))}
    ok = [lam for lam in grid if table[lam]["goal_error_max"] <= LAMBDA_GOAL_MARGIN]
    best = min(ok) if ok else min(grid, key=lambda lam: table[lam]["goal_error_max"])
    return {"lambda": best, "rule": f"smallest λ with every window's goal error <= {LAMBDA_GOAL_MARGIN} m",
            "n_windows": len(wins), "actors": list(TRAIN_ACTORS), "grid": {f"{k:g}": v for k, v in table.items()}}


def reaching_table(ck: Checkpoint, data_root, lam: float | None = None, solver: str = "gauss-newton",
                   ablations: bool = True, figure: Path | None = None) -> dict:
    """All rows of the reaching table (and optionally the Figure 3 PNG)."""
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, Predictor
    from trajopt_nlp.reaching import reaching_windows

    pred = Predictor(ck)
    lam = DEFAULT_LAMBDA if lam is None else lam
    wins = reaching_windows(data_root, pred.fps)
    log: list = []
    rows = reaching_rows(ck)
    rows["ours"] = ours_row(pred, lam, solver, log=log)
    t0 = time.perf_counter()
    ours_states = [rows["ours"](w) for w in wins]
    rows["ours"] = ours_states
    if ablations:
        for g in LAMBDA_GRID:
            if g != lam:
                rows[f"ours_lam_{g:g}"] = ours_row(pred, g, solver)
        rows["ours_hard"] = ours_row(pred, lam, solver, constraint="hard")
        for s in ABLATION_SOLVERS:
            if s != solver:
                rows[f"ours_{s}"] = ours_row(pred, lam, s)
    res = evaluate_reaching(wins, rows)
    res["ours"] = {"solver": solver, "lambda": lam, "per_window": log,
                   "failures": sum(r["status"] != "solved" for r in log),
                   "median_ms": float(np.median([r["ms"] for r in log]))}
    res["seconds"] = time.perf_counter() - t0
    if figure is not None:
        from trajopt_nlp.figures import example_from_window, plot_reaching_examples

        picks = _figure_picks(wins)
        gru = reaching_rows(ck)["gru"]
        examples = [example_from_window(wins[i], gru(wins[i]), ours_states[i]) for i in picks]
        plot_reaching_examples(examples, figure, labels=[wins[i].name for i in picks],
                               title="HDM05 test reaches: ground truth (grey), GRU (blue), ours (green), goal (star)")
    return res


def _figure_picks(wins) -> list[int]:
    """Two grabHighR and two depositFloorR windows with a full 1 s prediction (first of each actor)."""
    picks = []
    for cls in ("grabHighR", "depositFloorR"):
        for actor in ("mm", "tr"):
            for i, w in enumerate(wins):
                if w.motion_class == cls and w.actor == actor and w.n_pred == round(w.fps):
                    picks.append(i)
                    break
    return picks or [0]


def run_reaching(args: argparse.Namespace) -> int:
    ck = load_checkpoint(args.model)
    data = args.data or default_data_root()
    solver = args.solver or "gauss-newton"
    res = reaching_table(ck, data, solver=solver, figure=args.figure)
    title = "Table I on HDM05: right-hand reaches of the test actors (mm, tr)"
    write_results(res, args.json, args.markdown, title)
    print(markdown_reaching(res, title))
    if args.json:
        print(f"wrote {args.json}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m trajopt_nlp.table1 --select-lambda`` prints the λ validation table (train actors)."""
    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.table1")
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/lambda_selection.json"))
    args = p.parse_args(argv)
    from trajopt_nlp.predictor import Predictor

    out = select_lambda(Predictor.load(args.model), args.data or default_data_root())
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The paper's Table I and Figure 3 on HDM05 reaching windows, plus the ablations the paper lacks.

``trajopt-nlp evaluate --set reaching --json ... --markdown ... [--figure ...]`` runs, on the test
actors only: zerovel, constvel, gru, ours (GRU + trajectory optimisation with the predictor's
default solver, δ metric, ramp and λ), interp and minjerk; then the ablation rows ours_<metric>
(the other δ metrics, among them ours_identity, the paper's ‖δ‖²), ours_ramp0 (no time profile),
ours_lam_<λ> (λ sweep), ours_hard (hard goal constraint) and ours_<solver> (the other solvers).
The metric, ramp and λ are chosen by :func:`select_goal_config` on reaching windows of the *train*
actors (never on mm/tr). With the checkpoint's statistics the JSON has ``plausibility`` per row.

On your own data, ``--data DIR --test-files GLOB... [--hand left]`` finds the reaches of the test
files by the general arrival rule (:func:`trajopt_nlp.reaching.detect_reaches`) and gives the same
windows, rows and JSON (with ``hand_frame`` the reach's wrist, and the general rule's protocol).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from trajopt_nlp.checkpoint import Checkpoint, load_checkpoint
from trajopt_nlp.dataset import TRAIN_ACTORS, check_disjoint, default_data_root, test_clips
from trajopt_nlp.evaluate import evaluate_reaching, markdown_reaching, model_clips, reaching_rows, write_results

LAMBDA_GRID = (10.0, 100.0, 1000.0, 10000.0, 100000.0)
METRIC_GRID = ("identity", "diagonal", "learned")
RAMP_GRID = (0.0, 0.25, 0.5, 1.0, 2.0)
ABLATION_SOLVERS = ("gauss-newton", "newton", "scipy-lbfgsb")  # the exact-Hessian ones: trajopt_nlp/benchmark.py
#: A configuration may exceed the GRU's out-of-range fraction by at most this (issue: plausible poses).
PLAUSIBILITY_SLACK = 0.02


def ours_row(pred, lam: float, solver: str, constraint: str = "penalty", log: list | None = None,
             metric: str | None = None, ramp: float | None = None):
    """A row callable: the goal-conditioned prediction of one reaching window."""
    def row(w) -> np.ndarray:
        r = pred.predict(w.observed, goal=w.goal, skeleton=w.skeleton, horizon_s=w.predicted_s, lam=lam,
                         solver=solver, constraint=constraint, metric=metric, ramp=ramp, frame=w.hand_frame)
        if log is not None:
            log.append({"window": w.name, "status": r.status, "goal_error_m": r.goal_error,
                        "iterations": r.iterations, "ms": 1e3 * r.wall_time_s})
        return r.states
    return row


#: A λ must bring every train reach this close to its goal (a tenth of the predictor's goal tolerance).
LAMBDA_GOAL_MARGIN = 1e-3  # m


def _key(metric: str, ramp: float) -> str:
    return f"{metric}_ramp{ramp:g}"


def select_goal_config(pred, data_root, metrics=METRIC_GRID, ramps=RAMP_GRID, lambdas=LAMBDA_GRID,
                       solver: str = "gauss-newton", progress: bool = True) -> dict:
    """Choose the δ metric, its ramp and λ on the reaching windows of the *train* actors (never mm/tr).

    1. Every (metric, ramp) with the hard goal constraint (so λ plays no part): the body error per
       horizon and the plausibility (:mod:`trajopt_nlp.plausibility`). Eligible: body error ≤ the GRU's
       at every horizon and out-of-range fraction ≤ the GRU's + :data:`PLAUSIBILITY_SLACK`. Chosen: the
       eligible one with the lowest mean body error over the horizons (if none is eligible, the lowest
       mean body error).
    2. For it, the smallest λ of the penalty problem that brings *every* window within
       :data:`LAMBDA_GOAL_MARGIN` of its goal (the prediction closest to the GRU's that still reaches
       the goal); fallback: the lowest worst-case goal error.
    """
    from tqdm import tqdm

    from trajopt_nlp.reaching import reaches, reaching_windows

    wins = reaching_windows(data_root, pred.fps, shifted=False, reach_list=reaches(data_root, TRAIN_ACTORS))
    configs = [(m, r) for m in metrics for r in ramps]
    base = reaching_rows(pred.ck)
    rows = {k: base[k] for k in ("gru", "interp", "minjerk")}
    bar = tqdm(total=len(configs) + len(lambdas), desc="selection", disable=not progress)
    for m, r in configs:
        rows[_key(m, r)] = [ours_row(pred, 1.0, solver, "hard", metric=m, ramp=r)(w) for w in wins]
        bar.update()
    res = evaluate_reaching(wins, rows, stats=pred.ck.stats)
    gru_body = np.array(res["body"]["gru"])
    gru_oor = res["plausibility"]["gru"]["out_of_range_frac"] if "plausibility" in res else None
    table = {}
    for m, r in configs:
        k = _key(m, r)
        body = np.array(res["body"][k])
        entry = {"metric": m, "ramp": r, "body": body.tolist(), "wrist": res["wrist"][k],
                 "body_mean": float(body.mean()), "below_gru_everywhere": bool(np.all(body <= gru_body))}
        if gru_oor is not None:
            entry["plausibility"] = res["plausibility"][k]
            entry["plausible"] = bool(res["plausibility"][k]["out_of_range_frac"] <= gru_oor + PLAUSIBILITY_SLACK)
        entry["eligible"] = entry["below_gru_everywhere"] and entry.get("plausible", True)
        table[k] = entry
    eligible = [k for k in table if table[k]["eligible"]] or list(table)
    best = min(eligible, key=lambda k: table[k]["body_mean"])
    metric, ramp = table[best]["metric"], table[best]["ramp"]
    logs: dict[float, list] = {lam: [] for lam in lambdas}
    lam_table = {}
    for lam in lambdas:
        for w in wins:
            ours_row(pred, lam, solver, log=logs[lam], metric=metric, ramp=ramp)(w)
        lam_table[lam] = {"goal_error_max": float(max(e["goal_error_m"] for e in logs[lam])),
                          "goal_error_median": float(np.median([e["goal_error_m"] for e in logs[lam]]))}
        bar.update()
    bar.close()
    ok = [lam for lam in lambdas if lam_table[lam]["goal_error_max"] <= LAMBDA_GOAL_MARGIN]
    lam = min(ok) if ok else min(lambdas, key=lambda x: lam_table[x]["goal_error_max"])
    return {"metric": metric, "ramp": ramp, "lambda": lam,
            "rule": ("hard goal per (metric, ramp): eligible if body <= gru at every horizon and out_of_range_frac "
                     f"<= gru + {PLAUSIBILITY_SLACK}; chosen: the eligible one with the lowest mean body error; then "
                     f"the smallest λ with every window's goal error <= {LAMBDA_GOAL_MARGIN} m"),
            "n_windows": len(wins), "actors": list(TRAIN_ACTORS), "solver": solver,
            "horizons_ms": res["horizons_ms"], "gru": {"body": res["body"]["gru"], "wrist": res["wrist"]["gru"],
                                                      "plausibility": res.get("plausibility", {}).get("gru")},
            "truth_plausibility": res.get("plausibility", {}).get("truth"),
            "wrist_baselines": {k: res["wrist"][k] for k in ("interp", "minjerk")},
            "configs": table, "lambda_grid": {f"{k:g}": v for k, v in lam_table.items()}}


def reaching_table(ck: Checkpoint, data_root, lam: float | None = None, solver: str = "gauss-newton-adaptive",
                   ablations: bool = True, figure: Path | None = None, reach_list: list | None = None,
                   protocol: str | None = None, figure_title: str | None = None, goal_inference: bool = False,
                   hand: str = "right") -> dict:
    """All rows of the reaching table (and optionally the Figure 3 PNG).

    ``reach_list``: the reaches to make windows of (default: the HDM05 test actors' reaches);
    ``protocol``: how they were found (default: the HDM05 rule's text). ``goal_inference`` adds
    ``res["goal_inference"]``: top-1 over the true goal and 3 rotated distractors per window, and the
    GRU-only nearest-goal baseline (:mod:`trajopt_nlp.goal_inference`).
    """
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, DEFAULT_RAMP, Predictor
    from trajopt_nlp.reaching import reaching_windows

    pred = Predictor(ck)
    lam = DEFAULT_LAMBDA if lam is None else lam
    wins = reaching_windows(data_root, pred.fps, reach_list=reach_list)
    if not wins:
        raise ValueError("no reaching window: every reach is too early in its clip for 0.25 s of observation")
    log: list = []
    rows = reaching_rows(ck)
    rows["ours"] = ours_row(pred, lam, solver, log=log)
    t0 = time.perf_counter()
    ours_states = [rows["ours"](w) for w in wins]
    rows["ours"] = ours_states
    metric, ramp = pred.default_metric, DEFAULT_RAMP
    if ablations:
        for m in METRIC_GRID:
            if m != metric:
                rows[f"ours_{m}"] = ours_row(pred, lam, solver, metric=m)
        if ramp != 0:
            rows["ours_ramp0"] = ours_row(pred, lam, solver, ramp=0.0)
        for g in LAMBDA_GRID:
            if g != lam:
                rows[f"ours_lam_{g:g}"] = ours_row(pred, g, solver)
        rows["ours_hard"] = ours_row(pred, lam, solver, constraint="hard")
        for s in ABLATION_SOLVERS:
            if s != solver:
                rows[f"ours_{s}"] = ours_row(pred, lam, s)
    res = evaluate_reaching(wins, rows, stats=ck.stats, protocol=protocol)
    res["ours"] = {"solver": solver, "lambda": lam, "metric": metric, "ramp": ramp, "per_window": log,
                   "failures": sum(r["status"] != "solved" for r in log),
                   "median_ms": float(np.median([r["ms"] for r in log]))}
    if goal_inference:
        from trajopt_nlp.goal_inference import DEFAULT_TAU, summarise, window_costs

        res["goal_inference"] = summarise(window_costs(pred, wins, hand, solver=solver, lam=lam), DEFAULT_TAU)
    res["seconds"] = time.perf_counter() - t0
    if figure is not None:
        from trajopt_nlp.figures import example_from_window, plot_reaching_examples

        picks = _figure_picks(wins)
        gru = reaching_rows(ck)["gru"]
        examples = [example_from_window(wins[i], gru(wins[i]), ours_states[i]) for i in picks]
        plot_reaching_examples(examples, figure, labels=[wins[i].name for i in picks],
                               title=(figure_title or "HDM05 test reaches") + ": ground truth (grey), GRU (blue), "
                               "ours (green), goal (star)")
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
    return picks or [i for i, w in enumerate(wins) if w.n_pred == round(w.fps)][:4] or [0]


def run_reaching(args: argparse.Namespace) -> int:
    """``trajopt-nlp evaluate --set reaching``: HDM05's test reaches, or the general rule's on ``--test-files``."""
    ck = load_checkpoint(args.model)
    data = args.data or default_data_root()
    from trajopt_nlp.predictor import DEFAULT_SOLVER
    from trajopt_nlp.reaching import PEAK_SPEED, SPEED_PROTOCOL, STOP_HOLD_S, STOP_SPEED, speed_reaches

    solver = args.solver or DEFAULT_SOLVER
    hand = getattr(args, "hand", "right")
    test_files = getattr(args, "test_files", None)
    ablations = not getattr(args, "no_ablations", False)
    goal_inf = bool(getattr(args, "goal_inference", False))
    if test_files:
        clips = test_clips(data, test_files)
        check_disjoint(clips, model_clips(ck), "training or validation")
        reach_list = speed_reaches(clips, hand, frame_map=ck.skeleton.frame_map)
        for r in reach_list:
            ck.check_skeleton(r.motion.skeleton, str(r.clip.path))
        if not reach_list:
            raise ValueError(f"the general arrival rule found no {hand}-hand reach in the {len(clips)} test files "
                             f"(a speed peak of at least {PEAK_SPEED:g} m/s followed by a stop below {STOP_SPEED:g} "
                             f"m/s for {STOP_HOLD_S:g} s)")
        res = reaching_table(ck, data, solver=solver, figure=args.figure, reach_list=reach_list,
                             protocol=SPEED_PROTOCOL, ablations=ablations, figure_title=f"{hand}-hand test reaches",
                             goal_inference=goal_inf, hand=hand)
        title = f"Table I on {data}: {hand}-hand reaches of {len(clips)} test files (general arrival rule)"
    else:
        if hand != "right":
            raise ValueError("HDM05's reaching set is right-hand reaches (grabHighR, depositFloorR); for left-hand "
                             "reaches give --data DIR --test-files GLOB (general arrival rule)")
        res = reaching_table(ck, data, solver=solver, figure=args.figure, ablations=ablations,
                             goal_inference=goal_inf)
        title = "Table I on HDM05: right-hand reaches of the test actors (mm, tr)"
    print(markdown_reaching(res, title))
    write_results(res, args.json, args.markdown, title)
    if args.figure:
        print(f"wrote {args.figure}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m trajopt_nlp.table1``: choose the δ metric, ramp and λ on the train actors' reaches."""
    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.table1", description=main.__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/goal_config_selection.json"))
    p.add_argument("--markdown", type=Path, default=Path("benchmarks/results/goal_config_selection.md"))
    args = p.parse_args(argv)
    from trajopt_nlp.predictor import Predictor

    out = select_goal_config(Predictor.load(args.model), args.data or default_data_root())
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    args.markdown.write_text(markdown_selection(out))
    print(markdown_selection(out))
    return 0


def markdown_selection(sel: dict) -> str:
    """The selection JSON of :func:`select_goal_config` as markdown tables."""
    hs = sel["horizons_ms"]
    head = "| config | " + " | ".join(str(h) for h in hs) + " | mean | out of range | eligible |"
    sep = "| --- |" + " --- |" * (len(hs) + 3)

    def fmt(v):
        return " | ".join(f"{x:.3f}" for x in v)

    gru_p = (sel["gru"].get("plausibility") or {}).get("out_of_range_frac")
    lines = [f"# δ metric, ramp and λ chosen on the train actors' reaches ({sel['n_windows']} windows, "
             f"{', '.join(sel['actors'])})", "", f"Rule: {sel['rule']}.", "",
             f"**Chosen: metric `{sel['metric']}`, ramp {sel['ramp']:g}, λ = {sel['lambda']:g}.**", "",
             "## Body error (m), hard goal constraint", "", head, sep,
             f"| gru | {fmt(sel['gru']['body'])} | {np.mean(sel['gru']['body']):.4f} | "
             f"{'' if gru_p is None else f'{gru_p:.3f}'} | |"]
    for k, c in sel["configs"].items():
        oor = c.get("plausibility", {}).get("out_of_range_frac")
        lines.append(f"| {k} | {fmt(c['body'])} | {c['body_mean']:.4f} | {'' if oor is None else f'{oor:.3f}'} | "
                     f"{'yes' if c['eligible'] else 'no'} |")
    lines += ["", "## Right-wrist error (m), hard goal constraint", "",
              "| config | " + " | ".join(str(h) for h in hs) + " |", "| --- |" + " --- |" * len(hs),
              f"| gru | {fmt(sel['gru']['wrist'])} |"]
    lines += [f"| {k} | {fmt(v)} |" for k, v in sel.get("wrist_baselines", {}).items()]
    lines += [f"| {k} | {fmt(c['wrist'])} |" for k, c in sel["configs"].items()]
    lines += ["", f"## λ for the chosen configuration (penalty; goal error in m over the {sel['n_windows']} windows)",
              "", "| λ | max | median |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v['goal_error_max']:.2g} | {v['goal_error_median']:.2g} |"
              for k, v in sel["lambda_grid"].items()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())

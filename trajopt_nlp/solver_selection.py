"""Choose the predictor's default solver on the train actors' windows (never the test actors').

``python -m trajopt_nlp.solver_selection`` (writes ``benchmarks/results/solver_selection.{json,md}``):
seeded windows of the train actors (1 s observed, 1 s predicted, the goal is the true right wrist at
the end), each solved by every Gauss–Newton variant with the practical stop, and once to tol 1e-9
(Newton) as the reference of the key-joint deviation. Two passes, timings pooled; one thread. One row
is chosen among all of them (each Anderson memory is a row): the smallest cost among the rows with no
failure and within 1 mm of the reference on every window. The cost counts evaluations (calls of the
iterate: residual, Jacobian, key joints; each costs the same in every variant, so this is the time
without the machine's noise) plus forward evaluations (residual and key joints only, for the trial
expected to end the practical stop), weighted by their time ratio to an iterate measured in the same
run. It sets :data:`trajopt_nlp.predictor.DEFAULT_SOLVER` and :data:`trajopt_nlp.solvers.ANDERSON_MEMORY`
(``tests/test_readme.py`` checks them against the file).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # a timing script: one BLAS thread, set before numpy loads it

import numpy as np  # noqa: E402

#: (row name, solver, keyword arguments of make_solver)
CANDIDATES = (("gauss-newton", "gauss-newton", {}),
              ("gauss-newton-adaptive", "gauss-newton-adaptive", {}),
              ("gauss-newton-sr1", "gauss-newton-sr1", {}),
              *((f"gauss-newton-anderson, memory {m}", "gauss-newton", {"anderson": m}) for m in (1, 2, 3, 5)))
MAX_DEV_MM = 1.0


def train_windows(data, fps: float, n: int, seed: int):
    from trajopt_nlp.dataset import TRAIN_ACTORS, hdm05_clips, load_resampled
    from trajopt_nlp.evaluate import test_windows

    motions = load_resampled(hdm05_clips(data, TRAIN_ACTORS), fps)
    k = int(round(fps))
    wins = test_windows(motions, k, k, k // 2)
    pick = np.random.default_rng(seed).choice(len(wins), size=min(n, len(wins)), replace=False)
    return [wins[i] for i in sorted(pick)]


def forward_cost_ratio(nlp, p: np.ndarray, repeats: int = 200) -> float:
    """The time of one forward evaluation (``nlp.value``: residual, key joints) over one iterate's
    (``nlp.iterate``: the same plus the Jacobian), medians on the same point."""
    w = np.zeros(nlp.w.numel())

    def median_s(f) -> float:
        f(w, p)
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            f(w, p)
            ts.append(time.perf_counter() - t)
        return float(np.median(ts))

    return median_s(nlp.value_numeric) / median_s(nlp.iterate_numeric)


def run(args: argparse.Namespace) -> dict:
    import torch

    from trajopt_nlp.benchmark import _max_dev_mm
    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import key_joint_positions
    from trajopt_nlp.nlp import ProblemSpec
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, DEFAULT_RAMP, Predictor
    from trajopt_nlp.solvers import make_solver

    torch.set_num_threads(1)
    pred = Predictor.load(args.model)
    k = int(round(pred.fps))
    wins = train_windows(args.data or default_data_root(), pred.fps, args.windows, args.seed)
    cases = [(m.skeleton, m.states[s:s + k], key_joint_positions(m.skeleton, m.states[s + 2 * k - 1:s + 2 * k])[0, 1])
             for m, s in wins]
    refs = [pred.predict(obs, goal=g, solver="newton", skeleton=sk, tol=1e-9) for sk, obs, g in cases]
    frame = "right_wrist"
    spec = ProblemSpec(k, frame, "single", "penalty", pred.default_metric, DEFAULT_RAMP)
    solvers: dict[tuple, object] = {}  # (row, skeleton) -> solver on that skeleton's problem

    def solver_of(row: str, sk) -> object:
        if (row, id(sk)) not in solvers:
            _, name, kw = next(c for c in CANDIDATES if c[0] == row)
            solvers[(row, id(sk))] = make_solver(pred.problem(sk, spec), name, 1e-6, stop="practical", **kw)
        return solvers[(row, id(sk))]

    rows: dict[str, list] = {row: [] for row, _, _ in CANDIDATES}
    for _ in range(args.passes):
        for row, _, _ in CANDIDATES:
            for (sk, obs, g), ref in zip(cases, refs, strict=True):
                (win,) = pred._windows([obs], sk, 1.0)
                p = pred.problem(sk, spec).parameters(win.h0, win.x0, win.base.point_to_canonical(g), DEFAULT_LAMBDA,
                                                      win.offset)
                solver = solver_of(row, sk)
                t = time.perf_counter()
                res = solver.solve(p)
                dt = time.perf_counter() - t
                out = pred._prediction(win, res, g, frame, row, 1.0, 0.01, dt, {})
                rows[row].append((1e3 * dt, res.iterations, _max_dev_mm(out, ref), out.status,
                                  res.extra["evaluations"], res.extra["forward_evaluations"]))
    sk, obs, g = cases[0]
    (win,) = pred._windows([obs], sk, 1.0)
    nlp = pred.problem(sk, spec)
    ratio = forward_cost_ratio(nlp, nlp.parameters(win.h0, win.x0, win.base.point_to_canonical(g), DEFAULT_LAMBDA,
                                                   win.offset))
    table = {}
    for row, r in rows.items():
        ms = np.array([x[0] for x in r])
        table[row] = {"mean_ms": float(ms.mean()), "median_ms": float(np.median(ms)),
                      "p90_ms": float(np.percentile(ms, 90)),
                      "iterations_mean": float(np.mean([x[1] for x in r])),
                      "evaluations_mean": float(np.mean([x[4] for x in r])),
                      "forward_evaluations_mean": float(np.mean([x[5] for x in r])),
                      "cost_mean": float(np.mean([x[4] + ratio * x[5] for x in r])),
                      "max_key_joint_dev_mm": float(max(x[2] for x in r)),
                      "failures": int(sum(x[3] != "solved" for x in r))}
    ok = {n: v for n, v in table.items() if v["max_key_joint_dev_mm"] <= MAX_DEV_MM and v["failures"] == 0}
    chosen = min(ok, key=lambda n: ok[n]["cost_mean"]) if ok else None
    out = {"windows": len(cases), "seed": args.seed, "passes": args.passes, "actors": "train (bd, bk, dg)",
           "stop": "practical", "lambda": DEFAULT_LAMBDA, "metric": pred.default_metric, "rows": table,
           "chosen": chosen, "forward_cost_ratio": ratio,
           "rule": f"the smallest cost (mean: evaluations + {ratio:.2f} x forward evaluations, the measured "
                   f"time ratio) among rows with 0 failures and deviation <= {MAX_DEV_MM} mm"}
    return out


def markdown(out: dict) -> str:
    lines = [f"# Solver selection on the train actors ({out['windows']} windows, seed {out['seed']}, "
             f"{out['passes']} passes, practical stop, one thread)", "",
             "| solver | cost (mean) | evaluations (mean) | forward evaluations (mean) | mean ms | median ms | p90 ms "
             "| iterations (mean) | key-joint dev max (mm) | failures |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n, r in out["rows"].items():
        mark = "**" if n == out["chosen"] else ""
        lines.append(f"| {mark}{n}{mark} | {r['cost_mean']:.2f} | {r['evaluations_mean']:.2f} | "
                     f"{r['forward_evaluations_mean']:.2f} | {r['mean_ms']:.1f} | {r['median_ms']:.1f} | "
                     f"{r['p90_ms']:.1f} | {r['iterations_mean']:.2f} | {r['max_key_joint_dev_mm']:.3f} | "
                     f"{r['failures']} |")
    lines += ["", f"Chosen (bold): {out['rule']}. Key-joint deviation: the largest distance over every key joint "
              "and step from the same window solved to tol 1e-9 (Newton).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.solver_selection", description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--windows", type=int, default=80)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--passes", type=int, default=2)
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/solver_selection.json"))
    p.add_argument("--markdown", type=Path, default=Path("benchmarks/results/solver_selection.md"))
    args = p.parse_args(argv)
    out = run(args)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    args.markdown.write_text(markdown(out))
    print(markdown(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

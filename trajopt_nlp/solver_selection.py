"""Choose the predictor's default solver on the train actors' windows (never the test actors').

``python -m trajopt_nlp.solver_selection`` (writes ``benchmarks/results/solver_selection.{json,md}``):
the default serves two regimes, both measured on seeded windows of the train actors (1 s observed, 1 s
predicted, the goal is the true right wrist at the end): cold single predictions, and online updates
(each of a few windows replayed frame by frame, every update warm-started from the last δ shifted by
one step, as :class:`~trajopt_nlp.online.OnlinePredictor` does). Every Gauss–Newton variant solves
each with the practical stop, and Newton to tol 1e-9 gives the reference of the key-joint deviation.
Two passes, timings pooled; one thread. One row is chosen among all of them (each Anderson memory is
a row): the smallest cost, the mean of the two regimes' mean costs, among the rows with no failure
and within 1 mm of the reference on every window; rows within 1 % of it are ties, and the simplest
of them (the first in :data:`CANDIDATES`) is taken. The cost counts evaluations (calls of the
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
#: Costs within this fraction of the cheapest row's count as equal (the rows are ordered simplest first)
TIE_RTOL = 0.01


def choose(table: dict[str, dict]) -> str | None:
    """The rule: among rows with no failure and deviation <= MAX_DEV_MM, the first (in table order) whose cost
    is within TIE_RTOL of the cheapest; None if no row qualifies."""
    ok = {n: v for n, v in table.items() if v["max_key_joint_dev_mm"] <= MAX_DEV_MM and v["failures"] == 0}
    if not ok:
        return None
    best = min(v["cost_mean"] for v in ok.values())
    return next(n for n, v in ok.items() if v["cost_mean"] <= best * (1 + TIE_RTOL))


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


def online_replays(motions_windows, k: int, updates: int, clips: int):
    """(motion, start) of the first ``clips`` windows long enough to replay ``updates`` frames after their
    first observed second, then a second of future for the goal (the bench's online protocol)."""
    return [(m, s) for m, s in motions_windows if s + k + updates + k <= len(m.states)][:clips]


def run(args: argparse.Namespace) -> dict:
    import torch

    from trajopt_nlp.benchmark import _max_dev_mm
    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import key_joint_positions
    from trajopt_nlp.nlp import ProblemSpec
    from trajopt_nlp.online import shift_delta
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, DEFAULT_RAMP, Predictor
    from trajopt_nlp.solvers import make_solver

    torch.set_num_threads(1)
    pred = Predictor.load(args.model)
    k = int(round(pred.fps))
    wins = train_windows(args.data or default_data_root(), pred.fps, args.windows, args.seed)

    def wrist(m, frame: int) -> np.ndarray:
        return key_joint_positions(m.skeleton, m.states[frame:frame + 1])[0, 1]

    # one regime: cold single predictions; the other: online updates, each warm-started from the last
    cold = [[(m.skeleton, m.states[s:s + k], wrist(m, s + 2 * k - 1))] for m, s in wins]
    online = [[(m.skeleton, m.states[s + j:s + j + k], wrist(m, s + args.online_updates + 2 * k - 1))
               for j in range(args.online_updates)]
              for m, s in online_replays(wins, k, args.online_updates, args.online_clips)]
    regimes = {"cold": cold, "online": online}
    refs = {name: [[pred.predict(obs, goal=g, solver="newton", skeleton=sk, tol=1e-9) for sk, obs, g in seq]
                   for seq in seqs] for name, seqs in regimes.items()}
    frame = "right_wrist"
    spec = ProblemSpec(k, frame, "single", "penalty", pred.default_metric, DEFAULT_RAMP)
    metric = pred.metric(spec.metric, spec.ramp)
    solvers: dict[tuple, object] = {}  # (row, skeleton) -> solver on that skeleton's problem

    def solver_of(row: str, sk) -> object:
        if (row, id(sk)) not in solvers:
            _, name, kw = next(c for c in CANDIDATES if c[0] == row)
            solvers[(row, id(sk))] = make_solver(pred.problem(sk, spec), name, 1e-6, stop="practical", **kw)
        return solvers[(row, id(sk))]

    rows: dict[str, dict[str, list]] = {row: {name: [] for name in regimes} for row, _, _ in CANDIDATES}
    for _ in range(args.passes):
        for row, _, _ in CANDIDATES:
            for name, seqs in regimes.items():
                for seq, seq_refs in zip(seqs, refs[name], strict=True):
                    last = None
                    for (sk, obs, g), ref in zip(seq, seq_refs, strict=True):
                        (win,) = pred._windows([obs], sk, 1.0)
                        p = pred.problem(sk, spec).parameters(win.h0, win.x0, win.base.point_to_canonical(g),
                                                              DEFAULT_LAMBDA, win.offset)
                        w0 = None if last is None else metric.whiten(shift_delta(last)).ravel()
                        solver = solver_of(row, sk)
                        t = time.perf_counter()
                        res = solver.solve(p, w0)
                        dt = time.perf_counter() - t
                        out = pred._prediction(win, res, g, frame, row, 1.0, 0.01, dt, {})
                        last = res.delta
                        rows[row][name].append((1e3 * dt, res.iterations, _max_dev_mm(out, ref), out.status,
                                                res.extra["evaluations"], res.extra["forward_evaluations"]))
    sk, obs, g = cold[0][0]
    (win,) = pred._windows([obs], sk, 1.0)
    nlp = pred.problem(sk, spec)
    ratio = forward_cost_ratio(nlp, nlp.parameters(win.h0, win.x0, win.base.point_to_canonical(g), DEFAULT_LAMBDA,
                                                   win.offset))

    def summary(r: list) -> dict:
        ms = np.array([x[0] for x in r])
        return {"mean_ms": float(ms.mean()), "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
                "iterations_mean": float(np.mean([x[1] for x in r])),
                "evaluations_mean": float(np.mean([x[4] for x in r])),
                "forward_evaluations_mean": float(np.mean([x[5] for x in r])),
                "cost_mean": float(np.mean([x[4] + ratio * x[5] for x in r])),
                "max_key_joint_dev_mm": float(max(x[2] for x in r)),
                "failures": int(sum(x[3] != "solved" for x in r))}

    table = {}
    for row, by_regime in rows.items():
        parts = {name: summary(r) for name, r in by_regime.items()}
        table[row] = {"cost_mean": float(np.mean([v["cost_mean"] for v in parts.values()])),
                      "max_key_joint_dev_mm": max(v["max_key_joint_dev_mm"] for v in parts.values()),
                      "failures": sum(v["failures"] for v in parts.values()), **parts}
    chosen = choose(table)
    return {"windows": len(cold), "online_clips": len(online), "online_updates": args.online_updates,
            "seed": args.seed, "passes": args.passes, "actors": "train (bd, bk, dg)",
            "stop": "practical", "lambda": DEFAULT_LAMBDA, "metric": pred.default_metric, "rows": table,
            "chosen": chosen, "forward_cost_ratio": ratio,
            "rule": f"the smallest cost (the mean of the two regimes' means of evaluations + {ratio:.2f} x forward "
                    f"evaluations, the measured time ratio) among rows with 0 failures and deviation <= "
                    f"{MAX_DEV_MM} mm in both; rows within {100 * TIE_RTOL:g} % of it tie, and the first of them "
                    "in the table (the simpler method, the smaller memory) is chosen"}


def markdown(out: dict) -> str:
    lines = [f"# Solver selection on the train actors ({out['windows']} cold windows and {out['online_clips']} "
             f"clips of {out['online_updates']} online updates, seed {out['seed']}, {out['passes']} passes, practical "
             "stop, one thread)", "",
             "| solver | cost (mean of both) | cold: cost | evaluations | forward | median ms | p90 ms "
             "| online: cost | evaluations | forward | median ms | p90 ms | key-joint dev max (mm) | failures |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n, r in out["rows"].items():
        mark = "**" if n == out["chosen"] else ""
        cells = [f"{mark}{n}{mark}", f"{r['cost_mean']:.2f}"]
        for regime in ("cold", "online"):
            v = r[regime]
            cells += [f"{v['cost_mean']:.2f}", f"{v['evaluations_mean']:.2f}", f"{v['forward_evaluations_mean']:.2f}",
                      f"{v['median_ms']:.1f}", f"{v['p90_ms']:.1f}"]
        cells += [f"{r['max_key_joint_dev_mm']:.3f}", str(r["failures"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Chosen (bold): {out['rule']}. Key-joint deviation: the largest distance over every key joint "
              "and step from the same window solved to tol 1e-9 (Newton). Online: each update observes the next "
              "frame and starts from the last δ shifted by one step (`OnlinePredictor`'s warm start).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.solver_selection", description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--windows", type=int, default=80)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--passes", type=int, default=2)
    p.add_argument("--online-clips", type=int, default=6, help="windows replayed frame by frame")
    p.add_argument("--online-updates", type=int, default=20, help="consecutive frames replayed per window")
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

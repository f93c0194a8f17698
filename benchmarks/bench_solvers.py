"""Solver benchmark: every solver on the same goal-conditioned predictions, in one run.

``python -m benchmarks.bench_solvers --json benchmarks/results/solvers.json --markdown
benchmarks/results/solvers.md`` (or ``trajopt-nlp bench ...``). Windows come from the test actors
(1 s observed, 1 s predicted, the goal is the true right-wrist position at the end). Every solver
gets the same tolerance; the torch-lbfgs baseline runs in the same process, one thread for all.
Build times (graph construction, solver set-up) are reported apart from the per-prediction times.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

DEFAULT_SOLVERS = ("gauss-newton", "newton", "scipy-lbfgsb", "ipopt-lbfgs", "torch-lbfgs")
#: Left out by default, measured: building IPOPT's exact Lagrangian Hessian for the shipped model
#: (multiple shooting, T = 24, H = 128) had not finished after 5 minutes, with the SX-expanded step as
#: well as with the kernel variant. tests/test_nlp.py runs exact-Hessian IPOPT on small models.
EXCLUDED = {"ipopt": "exact-Hessian build > 300 s at H = 128, T = 24 (see the module's EXCLUDED note)",
            "sqpmethod": "exact Hessian, same build cost as ipopt",
            "alpaqa": "PANOC needed > 5 min for the 24 benchmark windows (stopped); tested on small models"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/solvers.json"))
    p.add_argument("--markdown", type=Path, default=Path("benchmarks/results/solvers.md"))
    p.add_argument("--model", type=Path, default=None, help="checkpoint (default: the shipped model)")
    p.add_argument("--data", type=Path, default=None, help="HDM05 folder (default ../shared/data/hdm05)")
    p.add_argument("--windows", type=int, default=20, help="number of test windows (>= 20)")
    p.add_argument("--solvers", nargs="*", default=list(DEFAULT_SOLVERS))
    p.add_argument("--lam", type=float, default=None, help="goal weight (default: the predictor's)")
    p.add_argument("--tol", type=float, default=None, help="first-order tolerance shared by all solvers")
    p.add_argument("--seed", type=int, default=0)


def bench_windows(data, fps: float, n: int, seed: int):
    """``n`` seeded windows (1 s observed + 1 s predicted) from all clips of the test actors."""
    from trajopt_nlp.dataset import TEST_ACTORS, hdm05_clips, load_resampled
    from trajopt_nlp.evaluate import test_windows

    motions = load_resampled(hdm05_clips(data, TEST_ACTORS), fps)
    k = int(round(fps))
    wins = test_windows(motions, k, k, k // 2)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(wins), size=min(n, len(wins)), replace=False)
    return [wins[i] for i in sorted(pick)]


def time_value_and_gradient(pred, nlp, p: np.ndarray, repeats: int = 30) -> dict:
    """One V+∇V evaluation: CasADi (the NLP's Function) against torch autograd on the same model."""
    import torch

    w = np.zeros(nlp.w.numel()) + 1e-3
    for _ in range(3):
        nlp.f_grad(w, p)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        nlp.f_grad(w, p)
        ts.append(time.perf_counter() - t)
    m = pred.model
    d, steps = m.cfg.state_dim, nlp.T
    nh = nlp.nh
    lh = m.cfg.num_layers * m.cfg.hidden_size
    h = torch.as_tensor(p[:lh]).reshape(m.cfg.num_layers, 1, m.cfg.hidden_size)
    x_prev = torch.as_tensor(p[lh:nh])[None] if nh > lh else None
    x0 = torch.as_tensor(p[nh:nh + d])[None]  # offset is zero here
    delta = torch.full((1, steps, d), 1e-3, dtype=torch.float64, requires_grad=True)
    tt = []
    for i in range(repeats + 3):
        t = time.perf_counter()
        s = m.decode(h, x0, steps, delta, x_prev)
        v = (delta ** 2).sum() + (s[0, -1] ** 2).sum()
        (g,) = torch.autograd.grad(v, delta)
        if i >= 3:
            tt.append(time.perf_counter() - t)
    hs, nl = m.cfg.hidden_size, m.cfg.num_layers
    macs = steps * (3 * hs * d + 3 * hs * hs + (nl - 1) * 6 * hs * hs + d * hs)
    return {"casadi_ms": 1e3 * float(np.median(ts)), "torch_ms": 1e3 * float(np.median(tt)),
            "ratio_casadi_over_torch": float(np.median(ts) / np.median(tt)),
            "flops_forward_sweep": 2 * macs, "note": "torch: decoder + a stand-in quadratic of s_T (no FK)"}


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import key_joint_positions
    from trajopt_nlp.nlp import ProblemSpec
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, Predictor
    from trajopt_nlp.solvers import DEFAULT_TOL

    torch.set_num_threads(1)
    if args.windows < 20:
        raise ValueError("the benchmark needs at least 20 windows")
    lam = DEFAULT_LAMBDA if args.lam is None else args.lam
    tol = DEFAULT_TOL if args.tol is None else args.tol
    pred = Predictor.load(args.model)
    fps = pred.fps
    steps = int(round(fps))
    wins = bench_windows(args.data or default_data_root(), fps, args.windows, args.seed)
    cases = []
    for m, s in wins:
        obs = m.states[s:s + steps]
        goal = key_joint_positions(m.skeleton, m.states[s + 2 * steps - 1:s + 2 * steps])[0, 1]
        cases.append((m, obs, goal))
    results: dict = {}
    build: dict = {}
    for name in args.solvers:
        t = time.perf_counter()
        pred.predict(cases[0][1], goal=cases[0][2], solver=name, skeleton=cases[0][0].skeleton, lam=lam, tol=tol)
        build[name] = time.perf_counter() - t  # first call: graph + solver set-up + one solve
        rows = []
        for m, obs, goal in cases:
            r = pred.predict(obs, goal=goal, solver=name, skeleton=m.skeleton, lam=lam, tol=tol)
            rows.append((r.wall_time_s, r.iterations, r.cost, r.goal_error, r.status))
        ms = np.array([1e3 * r[0] for r in rows])
        results[name] = {
            "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "iterations_median": float(np.median([r[1] for r in rows])),
            "cost_median": float(np.median([r[2] for r in rows])),
            "goal_error_m_median": float(np.median([r[3] for r in rows])),
            "goal_error_m_max": float(np.max([r[3] for r in rows])),
            "failures": int(sum(r[4] != "solved" for r in rows)),
            "first_call_s": build[name],
        }
        print(f"{name:>13}: median {results[name]['median_ms']:.1f} ms, p90 {results[name]['p90_ms']:.1f} ms, "
              f"goal error median {results[name]['goal_error_m_median']:.4f} m, failures "
              f"{results[name]['failures']}", flush=True)
    m0, obs0, goal0 = cases[0]
    spec = ProblemSpec(steps, "right_wrist")
    nlp = pred.problem(m0.skeleton, spec)
    h0 = np.zeros(nlp.nh)
    p = nlp.parameters(h0, np.zeros(nlp.d), goal0, lam, np.zeros(nlp.d))
    evals = time_value_and_gradient(pred, nlp, p)
    out = {"n_windows": len(cases), "horizon_steps": steps, "fps": fps, "lambda": lam, "tol": tol,
           "export_variant": getattr(pred.decoder, "variant", None), "solvers": results,
           "value_and_gradient": evals, "threads": 1,
           "excluded": {k: v for k, v in EXCLUDED.items() if k not in results}}
    if "torch-lbfgs" in results:
        base = results["torch-lbfgs"]["median_ms"]
        for r in results.values():
            r["speedup_vs_torch_lbfgs"] = base / r["median_ms"]
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    args.markdown.parent.mkdir(parents=True, exist_ok=True)
    args.markdown.write_text(markdown(out))
    print(markdown(out))
    return 0


def markdown(out: dict) -> str:
    lines = [f"# Solver benchmark ({out['n_windows']} test windows, T = {out['horizon_steps']} steps at "
             f"{out['fps']:g} Hz, λ = {out['lambda']:g}, tol = {out['tol']:g}, one thread)", "",
             "| solver | median ms | p90 ms | iterations | V median | goal error median (m) | goal error max (m) "
             "| failures | speed-up vs torch-lbfgs |", "| --- |" + " --- |" * 8]
    for name, r in out["solvers"].items():
        lines.append(f"| {name} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['iterations_median']:.0f} | "
                     f"{r['cost_median']:.4g} | {r['goal_error_m_median']:.4f} | {r['goal_error_m_max']:.4f} | "
                     f"{r['failures']} | {r.get('speedup_vs_torch_lbfgs', float('nan')):.2f} |")
    e = out["value_and_gradient"]
    lines += ["", f"One V+∇V evaluation: CasADi {e['casadi_ms']:.2f} ms, torch autograd {e['torch_ms']:.2f} ms "
              f"(ratio {e['ratio_casadi_over_torch']:.2f}); one forward sweep is {e['flops_forward_sweep'] / 1e6:.2f} "
              "MFLOP.", "", "Times are per prediction, after a first call that builds the graphs "
              "(`first_call_s` in the JSON). A failure is any status but `solved` (goal within 1 cm).", ""]
    for k, v in out.get("excluded", {}).items():
        lines.append(f"- `{k}` not run: {v}.")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_solvers", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())

"""Solver benchmark: every solver on the same goal-conditioned predictions, in one run.

``trajopt-nlp bench --json benchmarks/results/solvers.json --markdown benchmarks/results/solvers.md``
(or ``python -m trajopt_nlp.benchmark ...``; the source tree's ``python -m benchmarks.bench_solvers`` is a
thin script around :func:`main`). Windows come from the test actors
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

DEFAULT_SOLVERS = ("gauss-newton-anderson", "gauss-newton-adaptive", "gauss-newton", "gauss-newton-sr1", "newton",
                   "scipy-lbfgsb", "ipopt-lbfgs", "ipopt", "fatrop", "torch-gauss-newton", "torch-lbfgs")
#: Left out by default, with the measured reason.
EXCLUDED = {"sqpmethod": "exact Hessian of the single-shooting problem (CasADi's own, dense 1488 x 1488): its build "
                         "did not finish in 5 min; on multiple shooting it converges to another local minimum "
                         "(tests/test_nlp.py), so it is tested on small models only"}
#: alpaqa runs on the first window only, in a subprocess with this time limit, and its outcome is the reason
ALPAQA_PROBE_S = 180.0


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
    p.add_argument("--online-clips", type=int, default=4, help="clips replayed frame by frame")
    p.add_argument("--online-updates", type=int, default=20, help="consecutive frames replayed per clip")
    p.add_argument("--batch", type=int, default=64, help="windows of one skeleton in the batch")
    p.add_argument("--alpaqa-probe", action="store_true", help=argparse.SUPPRESS)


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
    prm = nlp.unpack(p)
    lh = m.cfg.num_layers * m.cfg.hidden_size  # the carry: the layers' hidden states, then x_prev if any
    h = torch.as_tensor(prm.h0[:lh]).reshape(m.cfg.num_layers, 1, m.cfg.hidden_size)
    x_prev = torch.as_tensor(prm.h0[lh:])[None] if nlp.nh > lh else None
    x0 = torch.as_tensor(prm.x0)[None]  # offset is zero here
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


def _max_dev_mm(a, b) -> float:
    """Largest distance (mm) over every key joint and step between two predictions."""
    return 1e3 * max(float(np.max(np.linalg.norm(a.key_joints[k] - b.key_joints[k], axis=1))) for k in a.key_joints)


def _timing(ms: list[float]) -> dict:
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90))}


def probe_alpaqa(args: argparse.Namespace, timeout_s: float) -> str:
    """Build and run alpaqa on the first window in a subprocess with a time limit; the outcome is the reason
    it is not in the table (its nlpsol construction generates second-order functions of the whole graph)."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "trajopt_nlp.benchmark", "--solvers", "alpaqa", "--alpaqa-probe",
           "--seed", str(args.seed)] + (["--model", str(args.model)] if args.model else []) + (
        ["--data", str(args.data)] if args.data else [])
    # the child imports this very copy of the library (a source checkout or an installed one)
    here = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)}
    t = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        return (f"probe on the first window: building alpaqa's solver (CasADi generates its second-order functions "
                f"of the whole 24-step graph) had not finished after {timeout_s:g} s; stopped")
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("alpaqa-probe:")]
    return (f"probe on the first window ({time.perf_counter() - t:.0f} s with the build): " + lines[-1][14:]) if lines \
        else f"probe failed: {out.stderr.strip().splitlines()[-1:]}"


def run_alpaqa_probe(args: argparse.Namespace) -> int:
    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import key_joint_positions
    from trajopt_nlp.predictor import Predictor

    pred = Predictor.load(args.model)
    steps = int(round(pred.fps))
    m, s = bench_windows(args.data or default_data_root(), pred.fps, 20, args.seed)[0]
    goal = key_joint_positions(m.skeleton, m.states[s + 2 * steps - 1:s + 2 * steps])[0, 1]
    t = time.perf_counter()
    r = pred.predict(m.states[s:s + steps], goal=goal, solver="alpaqa", skeleton=m.skeleton, stop="strict")
    ref = pred.predict(m.states[s:s + steps], goal=goal, solver="newton", skeleton=m.skeleton, tol=1e-9)
    print(f"alpaqa-probe: status {r.status} in {r.wall_time_s:.1f} s of solving ({time.perf_counter() - t:.0f} s in "
          f"all), V {r.cost:.5g} against {ref.cost:.5g} at the optimum, goal error {r.goal_error:.3g} m")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.alpaqa_probe:
        return run_alpaqa_probe(args)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import key_joint_positions
    from trajopt_nlp.nlp import ProblemSpec
    from trajopt_nlp.online import OnlinePredictor
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, DEFAULT_RAMP, DEFAULT_SOLVER, DEFAULT_STOP, Predictor
    from trajopt_nlp.solvers import DEFAULT_TOL, GOAL_TOL, make_solver

    torch.set_num_threads(1)
    if args.windows < 20:
        raise ValueError("the benchmark needs at least 20 windows")
    lam = DEFAULT_LAMBDA if args.lam is None else args.lam
    tol = DEFAULT_TOL if args.tol is None else args.tol
    pred = Predictor.load(args.model)
    fps = pred.fps
    steps = int(round(fps))
    data = args.data or default_data_root()
    wins = bench_windows(data, fps, args.windows, args.seed)

    def goal_of(m, s):  # the true right wrist at the end of the predicted second
        return key_joint_positions(m.skeleton, m.states[s + 2 * steps - 1:s + 2 * steps])[0, 1]

    cases = [(m, m.states[s:s + steps], goal_of(m, s)) for m, s in wins]
    # the reference of every deviation: the same window solved to tol 1e-9 (Newton with exact curvature)
    refs = [pred.predict(obs, goal=goal, solver="newton", skeleton=m.skeleton, lam=lam, tol=1e-9)
            for m, obs, goal in cases]
    results: dict = {}
    for name in args.solvers:
        t = time.perf_counter()
        pred.predict(cases[0][1], goal=cases[0][2], solver=name, skeleton=cases[0][0].skeleton, lam=lam, tol=tol,
                     stop="strict")
        first = time.perf_counter() - t  # first call: graph + solver set-up + one solve
        rows = []
        for (m, obs, goal), ref in zip(cases, refs, strict=True):
            r = pred.predict(obs, goal=goal, solver=name, skeleton=m.skeleton, lam=lam, tol=tol, stop="strict")
            rows.append((r.wall_time_s, r.iterations, r.cost, r.goal_error, r.status, _max_dev_mm(r, ref)))
        ms = [1e3 * r[0] for r in rows]
        results[name] = {
            **_timing(ms),
            "iterations_median": float(np.median([r[1] for r in rows])),
            "cost_median": float(np.median([r[2] for r in rows])),
            "goal_error_m_median": float(np.median([r[3] for r in rows])),
            "goal_error_m_max": float(np.max([r[3] for r in rows])),
            "max_key_joint_dev_mm": float(np.max([r[5] for r in rows])),
            "failures": int(sum(r[4] != "solved" for r in rows)),
            "solved": int(sum(r[4] == "solved" for r in rows)),
            "first_call_s": first,
        }
        print(f"{name:>22}: median {results[name]['median_ms']:.1f} ms, p90 {results[name]['p90_ms']:.1f} ms, "
              f"{results[name]['iterations_median']:.0f} iterations, failures {results[name]['failures']}", flush=True)
    excluded = {k: v for k, v in EXCLUDED.items() if k not in results}
    if "alpaqa" not in results:
        excluded["alpaqa"] = probe_alpaqa(args, ALPAQA_PROBE_S)

    # -- the practical stopping rule (the predictor's default) ------------------------------------
    # and, interleaved window by window, the same solver without its last-step trial (the previous default), and
    # the same in float64 (Predictor(precision="double"): the default's single-precision products are its speed)
    pred64 = Predictor(pred.ck, precision="double")
    prows, brows, drows = [], [], []
    for (m, obs, goal), ref in zip(cases, refs, strict=True):
        r = pred.predict(obs, goal=goal, solver=DEFAULT_SOLVER, skeleton=m.skeleton, lam=lam, stop=DEFAULT_STOP)
        prows.append((1e3 * r.wall_time_s, 1e3 * r.extra["predict_s"], r.iterations, r.status, _max_dev_mm(r, ref),
                      r.extra["evaluations"], r.extra["forward_evaluations"]))
        win, task, prm = pred.prepare(obs, goal, m.skeleton, solver=DEFAULT_SOLVER, lam=lam, tol=DEFAULT_TOL,
                                      stop=DEFAULT_STOP)
        base = make_solver(pred.problem(win.skeleton, task.spec), DEFAULT_SOLVER, DEFAULT_TOL, stop=DEFAULT_STOP,
                           last_step_trial=False)
        b = base.solve(prm)
        out_b = pred._prediction(win, b, goal, task.spec.frame, DEFAULT_SOLVER, 1.0, GOAL_TOL, b.wall_time_s, {})
        brows.append((1e3 * b.wall_time_s, b.iterations, out_b.status, _max_dev_mm(out_b, ref), b.extra["evaluations"]))
        d = pred64.predict(obs, goal=goal, solver=DEFAULT_SOLVER, skeleton=m.skeleton, lam=lam, stop=DEFAULT_STOP)
        drows.append((1e3 * d.wall_time_s, d.iterations, d.status, _max_dev_mm(d, ref), d.extra["evaluations"]))

    practical = {"solver": DEFAULT_SOLVER, "stop": DEFAULT_STOP, **_timing([r[0] for r in prows]),
                 "predict_median_ms": float(np.median([r[1] for r in prows])),
                 "iterations_median": float(np.median([r[2] for r in prows])),
                 "evaluations_mean": float(np.mean([r[5] for r in prows])),
                 "forward_evaluations_mean": float(np.mean([r[6] for r in prows])),
                 "max_key_joint_dev_mm": float(np.max([r[4] for r in prows])),
                 "failures": int(sum(r[3] != "solved" for r in prows)),
                 "precision": pred.problem(cases[0][0].skeleton, task.spec).precision,
                 "without_last_step_trial": _rows_summary(brows), "double_precision": _rows_summary(drows)}
    print(f"practical: {practical}", flush=True)

    # -- online: replay consecutive frames of several clips, with a fixed goal ------------------------
    # Each clip's stream runs its updates back to back, as a sensor drives them; then the same stream in float64;
    # then the references (and a third stream, each of whose updates follows a reference solve: the caches cold,
    # as the updates were measured until this stop).
    orows = []
    n_up = args.online_updates
    long_enough = [(m, s) for m, s in wins if s + steps + n_up + steps <= len(m.states)]
    replayed = long_enough[:args.online_clips]
    drows, crows, best = [], [], []  # the same updates in float64, after a reference solve each, best of 3 runs

    def stream(p: Predictor, m, s: int, goal: np.ndarray):
        op = OnlinePredictor(p, goal=goal, skeleton=m.skeleton, lam=lam)
        for f in m.states[s:s + steps - 1]:
            op.frames.append(f)
        return op

    for m, s in replayed:
        goal = goal_of(m, s + n_up)  # the wrist 1 s after the last update's window
        frames = m.states[s + steps - 1:s + steps - 1 + n_up]
        op, op64, cold = stream(pred, m, s, goal), stream(pred64, m, s, goal), stream(pred, m, s, goal)
        singles, windows = [], []
        for f in frames:
            singles.append(op.update(f))
            windows.append(np.stack(op.frames))
        # the same stream twice more, back to back: the same work (asserted), each update's least time of the three
        # (what this shared machine's other tenants let the code run at; the first run alone is the headline)
        again = [[o.update(f) for f in frames] for o in (stream(pred, m, s, goal), stream(pred, m, s, goal))]
        for r, *rs in zip(singles, *again, strict=True):
            if any(x.iterations != r.iterations for x in rs):
                raise RuntimeError("a replayed stream took other iterations: the best-of-3 rows are not the same work")
            best.append(1e3 * min(x.wall_time_s for x in (r, *rs)))
        doubles = [op64.update(f) for f in frames]
        for f, r, d, window in zip(frames, singles, doubles, windows, strict=True):
            ref = pred.predict(window, goal=goal, solver="newton", skeleton=m.skeleton, lam=lam, tol=1e-9)
            c = cold.update(f)
            orows.append((1e3 * r.wall_time_s, 1e3 * r.extra["predict_s"], r.iterations, r.status,
                          _max_dev_mm(r, ref)))
            drows.append((1e3 * d.wall_time_s, d.iterations, d.status, _max_dev_mm(d, ref), d.extra["evaluations"]))
            crows.append((1e3 * c.wall_time_s, c.iterations, c.status, _max_dev_mm(c, ref), c.extra["evaluations"]))
    online = {**_timing([r[0] for r in orows]), "predict_median_ms": float(np.median([r[1] for r in orows])),
              "iterations_median": float(np.median([r[2] for r in orows])),
              "max_key_joint_dev_mm": float(np.max([r[4] for r in orows])),
              "failures": int(sum(r[3] != "solved" for r in orows)), "updates": len(orows),
              "clips": len(replayed), "double_precision": _rows_summary(drows), "caches_cold": _rows_summary(crows),
              "best_of_3": _timing(best),
              "note": "each clip's updates back to back, as a stream runs; the float64 stream after it; caches_cold: "
                      "the same updates, each after a tol-1e-9 reference solve (how the online rows were measured "
                      "before); best_of_3: each update's least time over the first stream and two replays of it (the "
                      "same iterations), a measure of the machine's noise, not the headline"}
    print(f"online: {online}", flush=True)

    # -- batch: many windows of one skeleton in one call, against one at a time ---------------------
    pool = bench_windows(data, fps, 10 ** 6, args.seed)
    first_sk = pool[0][0].skeleton.name
    same = [(m, s) for m, s in pool if m.skeleton.name == first_sk][:args.batch]
    sk = same[0][0].skeleton
    obs_b = np.stack([m.states[s:s + steps] for m, s in same])
    goals_b = np.stack([goal_of(m, s) for m, s in same])
    pred.predict_batch(obs_b[:2], goals_b[:2], skeleton=sk, lam=lam)  # build
    t = time.perf_counter()
    batch_res = pred.predict_batch(obs_b, goals_b, skeleton=sk, lam=lam)
    t_batch = time.perf_counter() - t
    t = time.perf_counter()
    seq_res = [pred.predict(o, goal=g, skeleton=sk, lam=lam) for o, g in zip(obs_b, goals_b, strict=True)]
    t_seq = time.perf_counter() - t
    batch = {"n": len(same), "ms_per_prediction": 1e3 * t_batch / len(same),
             "sequential_ms_per_prediction": 1e3 * t_seq / len(same), "speedup": t_seq / t_batch,
             "failures": int(sum(r.status != "solved" for r in batch_res)),
             "max_key_joint_dev_mm_vs_sequential": float(max(_max_dev_mm(a, b) for a, b in
                                                             zip(batch_res, seq_res, strict=True))),
             "skeleton": first_sk, "note": "whole calls (encoder, solve, world frame), both with the practical stop"}
    print(f"batch: {batch}", flush=True)

    # -- where the time goes: one Gauss-Newton iterate and the rest of a prediction ---------------
    m0, obs0, goal0 = cases[0]
    iterate_ms = {}
    for precision in ("double", "single"):
        spec = ProblemSpec(steps, "right_wrist", "single", "penalty", pred.default_metric, DEFAULT_RAMP,
                           precision=precision)
        nlp = pred.problem(m0.skeleton, spec)
        p = nlp.parameters(np.zeros(nlp.nh), np.zeros(nlp.d), goal0, lam, np.zeros(nlp.d))
        w = np.zeros(nlp.w.numel()) + 1e-3
        nlp.gauss_newton_numeric(w, p)  # the call a Gauss-Newton iterate makes
        ts = []
        for _ in range(200):
            t = time.perf_counter()
            nlp.gauss_newton_numeric(w, p)
            ts.append(time.perf_counter() - t)
        iterate_ms[precision] = 1e3 * float(np.median(ts))
    spec = ProblemSpec(steps, "right_wrist", "single", "penalty", pred.default_metric, DEFAULT_RAMP)
    nlp = pred.problem(m0.skeleton, spec)  # float64, for the V+∇V comparison with torch
    p = nlp.parameters(np.zeros(nlp.nh), np.zeros(nlp.d), goal0, lam, np.zeros(nlp.d))
    unc = []
    for _ in range(10):
        r = pred.predict(obs0, skeleton=m0.skeleton)
        t = time.perf_counter()
        pred.predict(obs0, skeleton=m0.skeleton)
        unc.append(time.perf_counter() - t)
    profile = {"iterate_ms": iterate_ms["double"], "iterate_single_ms": iterate_ms["single"],
               "unconditioned_predict_ms": 1e3 * float(np.median(unc)),
               "note": "iterate = GoalNLP.gauss_newton: residual, 3 x (T·D) Jacobian, key joints, states, V, "
                       "gradient and the Gauss-Newton step in one CasADi call (one forward and three reverse sweeps), "
                       "median of 200 calls alone; a Gauss-Newton solve is (iterations + 1) iterates plus "
                       "numpy; a prediction adds the torch encoder and unconditioned decoder and the world-frame FK"}
    evals = time_value_and_gradient(pred, nlp, p)
    out = {"n_windows": len(cases), "horizon_steps": steps, "fps": fps, "lambda": lam, "tol": tol,
           "metric": pred.default_metric, "export_variant": getattr(pred.decoder, "variant", None),
           "solvers": results, "practical": practical, "online": online, "batch": batch, "profile": profile,
           "value_and_gradient": evals, "threads": 1, "excluded": excluded}
    for base in ("torch-lbfgs", "torch-gauss-newton"):
        if base in results:
            for r in results.values():
                r[f"speedup_vs_{base}"] = results[base]["median_ms"] / r["median_ms"]
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    args.markdown.parent.mkdir(parents=True, exist_ok=True)
    args.markdown.write_text(markdown(out))
    print(markdown(out))
    return 0


def markdown(out: dict) -> str:
    lines = [f"# Solver benchmark ({out['n_windows']} test windows, T = {out['horizon_steps']} steps at "
             f"{out['fps']:g} Hz, metric {out.get('metric')}, λ = {out['lambda']:g}, one thread)", "",
             f"## Every solver at the same first-order tolerance ({out['tol']:g})", "",
             "| solver | median ms | p90 ms | iterations | V median | goal error max (m) | key-joint dev max (mm) "
             "| solved | speed-up vs torch-gauss-newton | speed-up vs torch-lbfgs |", "| --- |" + " --- |" * 9]
    for name, r in out["solvers"].items():
        lines.append(f"| {name} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['iterations_median']:.0f} | "
                     f"{r['cost_median']:.4g} | {r['goal_error_m_max']:.4f} | {r['max_key_joint_dev_mm']:.3f} | "
                     f"{r['solved']}/{out['n_windows']} | {r.get('speedup_vs_torch-gauss-newton', float('nan')):.2f} | "
                     f"{r.get('speedup_vs_torch-lbfgs', float('nan')):.2f} |")
    pr, on, ba = out["practical"], out["online"], out["batch"]
    lines += ["", "Key-joint deviation: the largest distance over every key joint and step from the same window "
              "solved to tol 1e-9 (Newton). A failure is any status but `solved`.", "",
              "## The predictor's default (practical stop: key joints move < 0.1 mm, goal within 1 cm)", "",
              "| | median ms | p90 ms | whole predict, median ms | iterations | key-joint dev max (mm) | failures |",
              "| --- | --- | --- | --- | --- | --- | --- |",
              f"| {pr['solver']}, one window | {pr['median_ms']:.1f} | {pr['p90_ms']:.1f} | "
              f"{pr['predict_median_ms']:.1f} | {pr['iterations_median']:.0f} | {pr['max_key_joint_dev_mm']:.3f} | "
              f"{pr['failures']} |",
              *([f"| the same without the last-step trial (the previous default), interleaved | "
                 f"{nt['median_ms']:.1f} | {nt['p90_ms']:.1f} | | {nt['iterations_median']:.0f} | "
                 f"{nt['max_key_joint_dev_mm']:.3f} | {nt['failures']} |"] if (nt := pr.get("without_last_step_trial"))
                else []),
              *double_row("the same in float64 (`precision=\"double\"`), interleaved", pr),
              f"| online, warm-started ({on['updates']} updates, {on['clips']} clips) | {on['median_ms']:.1f} | "
              f"{on['p90_ms']:.1f} | {on['predict_median_ms']:.1f} | {on['iterations_median']:.0f} | "
              f"{on['max_key_joint_dev_mm']:.3f} | {on['failures']} |",
              *([f"| the same updates, each one's least time over its stream and two replays of it | "
                 f"{b['median_ms']:.1f} | {b['p90_ms']:.1f} | | | | |"] if (b := on.get("best_of_3")) else []),
              *double_row("online in float64, the same clips' streams after them", on),
              *([f"| online, each update after a reference solve (caches cold) | {c['median_ms']:.1f} | "
                 f"{c['p90_ms']:.1f} | | {c['iterations_median']:.0f} | {c['max_key_joint_dev_mm']:.3f} | "
                 f"{c['failures']} |"] if (c := on.get("caches_cold")) else []), "",
              "The default solves of the goal term take the decoder's weight products in float32 (`Predictor(precision="
              "\"auto\")`, everything else float64); the float64 rows are the same solves with `precision=\"double\"`.",
              "",
              f"Batch of {ba['n']} windows in one `predict_batch` call: {ba['ms_per_prediction']:.1f} ms per "
              f"prediction, against {ba['sequential_ms_per_prediction']:.1f} ms one at a time ({ba['speedup']:.2f}x); "
              f"{ba['failures']} failures, largest key-joint difference to the sequential predictions "
              f"{ba['max_key_joint_dev_mm_vs_sequential']:.3f} mm.", ""]
    pf, e = out["profile"], out["value_and_gradient"]
    single = f" ({pf['iterate_single_ms']:.2f} ms with float32 products)" if "iterate_single_ms" in pf else ""
    lines += [f"Profile: one Gauss–Newton iterate costs {pf['iterate_ms']:.2f} ms{single}; an unconditioned prediction "
              f"(encoder, decoder, FK) {pf['unconditioned_predict_ms']:.2f} ms. One V+∇V: CasADi "
              f"{e['casadi_ms']:.2f} ms, torch autograd {e['torch_ms']:.2f} ms; one forward sweep is "
              f"{e['flops_forward_sweep'] / 1e6:.2f} MFLOP.",
              "", "Times are per prediction, after a first call that builds the graphs (`first_call_s` in the "
              "JSON).", ""]
    for k, v in out.get("excluded", {}).items():
        lines.append(f"- `{k}` not in the table: {v}.")
    lines.append("")
    return "\n".join(lines)


def double_row(label: str, row: dict, digits: int = 3) -> list[str]:
    """The markdown table row of a result's float64 twin (``row["double_precision"]``), if it has one."""
    d = row.get("double_precision")
    if not d:
        return []
    return [f"| {label} | {d['median_ms']:.1f} | {d['p90_ms']:.1f} | | {d['iterations_median']:.0f} | "
            f"{d['max_key_joint_dev_mm']:.{digits}f} | {d['failures']} |"]


def _rows_summary(rows: list[tuple]) -> dict:
    """Timing, iterations, evaluations, deviation and failures of rows (ms, iterations, status, dev mm, evaluations)."""
    return {**_timing([r[0] for r in rows]), "iterations_median": float(np.median([r[1] for r in rows])),
            "evaluations_mean": float(np.mean([r[4] for r in rows])),
            "max_key_joint_dev_mm": float(np.max([r[3] for r in rows])),
            "failures": int(sum(r[2] != "solved" for r in rows))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.benchmark", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())

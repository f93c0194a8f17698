"""Benchmark the CasADi export variants of the GRU decoder against torch autograd.

For random-weight models (state_dim 62, the HDM05 layout) and each hidden size, times (medians,
float64, one thread) of V(δ) = ‖δ‖² + λ‖A s_T − p‖² (A: a fixed random 3xD stand-in for the hand
FK), V+∇V, the 3 x T*D Jacobian of A s_T (what Gauss-Newton needs) and one Hessian-vector product,
for every variant and for torch in the same run; plus export/build time and the matvec FLOPs of
one forward sweep (2 * multiply-adds). The machine is noisy: compare ratios within one run.

    python -m benchmarks.bench_export --hidden 64 128 256 --steps 24 --repeats 20
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: import the library of this source tree, not another install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from trajopt_nlp.export import VARIANTS, export_decoder  # noqa: E402
from trajopt_nlp.model import GRUConfig, MotionGRU  # noqa: E402

STATE_DIM = 62
LAM = 10.0
RESULTS = Path(__file__).resolve().parent / "results"
# (label, variant, unroll); "kernel/mapaccum" shows what the inline unrolling buys; "kernel/fused" is the first-order
# rollout of the per-iterate Functions (the fused C step, inlined into the caller's graph; no Hessian-vector product)
CASES = [(v, v, None) for v in VARIANTS] + [("kernel/mapaccum", "kernel", "mapaccum"),
                                            ("kernel/fused (first order)", "kernel", "fused")]


def median_ms(fn: Callable[[], object], repeats: int, budget_s: float) -> float:
    """Median wall time in ms of ``fn()`` over up to ``repeats`` calls (at least 3, within ``budget_s``)."""
    fn()  # warm-up (jit compiles, caches)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeats and (len(times) < 3 or time.perf_counter() - start < budget_s):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def forward_flops(D: int, H: int, L: int, T: int) -> int:
    """2 * multiply-adds of the decoder's mat-vecs over T steps."""
    macs = sum(3 * H * (D if i == 0 else H) + 3 * H * H for i in range(L)) + D * H
    return 2 * macs * T


def make_problem(H: int, L: int, seed: int = 0):
    torch.manual_seed(seed)
    model = MotionGRU(GRUConfig(STATE_DIM, H, L)).double().eval()
    rng = np.random.default_rng(seed)
    h0 = rng.standard_normal(L * H) * 0.3
    x0 = rng.standard_normal(STATE_DIM)
    A = rng.standard_normal((3, STATE_DIM)) / STATE_DIM ** 0.5
    p = rng.standard_normal(3)
    return model, h0, x0, A, p


def bench_torch(model: MotionGRU, h0, x0, A, p, T: int, delta: np.ndarray, vdir: np.ndarray,
                repeats: int, budget: float) -> dict:
    L, H, D = model.cfg.num_layers, model.cfg.hidden_size, model.cfg.state_dim
    h0t, x0t = torch.tensor(h0).view(L, 1, H), torch.tensor(x0).view(1, D)
    At, pt = torch.tensor(A), torch.tensor(p)
    d0, v0 = torch.tensor(delta.T.copy()), torch.tensor(vdir.T.copy())  # [T, D]

    def goal(d: torch.Tensor) -> torch.Tensor:
        return At @ model.decode(h0t, x0t, T, d[None])[0, -1]

    def V(d: torch.Tensor) -> torch.Tensor:
        return (d ** 2).sum() + LAM * ((goal(d) - pt) ** 2).sum()

    def v_only():
        with torch.no_grad():
            return V(d0)

    def v_grad():
        d = d0.clone().requires_grad_(True)
        val = V(d)
        val.backward()
        return val, d.grad

    def jac():
        return torch.autograd.functional.jacobian(goal, d0, vectorize=True)

    def hvp():
        return torch.func.jvp(torch.func.grad(V), (d0,), (v0,))[1]

    return {"V_ms": median_ms(v_only, repeats, budget), "VG_ms": median_ms(v_grad, repeats, budget),
            "J_ms": median_ms(jac, repeats, budget), "Hv_ms": median_ms(hvp, repeats, budget),
            "V": float(v_only()), "grad": v_grad()[1].numpy().T.copy()}


def bench_casadi(model: MotionGRU, variant: str, unroll: str | None, h0, x0, A, p, T: int,
                 delta: np.ndarray, vdir: np.ndarray, repeats: int, budget: float) -> dict:
    D = model.cfg.state_dim
    t0 = time.perf_counter()
    g = export_decoder(model, variant)
    De, Vd = ca.MX.sym("delta", D, T), ca.MX.sym("v", D, T)
    first_order = unroll == "fused"
    if first_order:
        S = g.first_order_rollout(T).call([ca.DM(h0), ca.DM(x0), De], True, False)[0]
    else:
        S = g.rollout(T, unroll)(h0, x0, De)
    goal = ca.mtimes(ca.DM(A), S[:, -1])
    V = ca.sumsqr(De) + LAM * ca.sumsqr(goal - ca.DM(p))
    G = ca.gradient(V, De)
    fV = ca.Function("V", [De], [V])
    fVG = ca.Function("VG", [De], [V, G])
    fJ = ca.Function("J", [De], [ca.jacobian(goal, ca.vec(De))])
    fHv = None if first_order else ca.Function("Hv", [De, Vd], [ca.jtimes(G, De, Vd)])
    for f, args in ((fV, (delta,)), (fVG, (delta,)), (fJ, (delta,)), (fHv, (delta, vdir))):
        if f is not None:
            f(*args)  # includes jit compilation of derivatives
    build_s = time.perf_counter() - t0
    val, grad = fVG(delta)
    return {"variant": g.variant, "build_s": build_s,
            "V_ms": median_ms(lambda: fV(delta), repeats, budget),
            "VG_ms": median_ms(lambda: fVG(delta), repeats, budget),
            "J_ms": median_ms(lambda: fJ(delta), repeats, budget),
            "Hv_ms": None if fHv is None else median_ms(lambda: fHv(delta, vdir), repeats, budget),
            "V": float(val), "grad": np.array(grad)}


def run(hidden: list[int], steps: int, layers: int, repeats: int, budget: float, cases: list) -> dict:
    torch.set_num_threads(1)
    rows = []
    for H in hidden:
        model, h0, x0, A, p = make_problem(H, layers)
        rng = np.random.default_rng(H)
        delta = rng.standard_normal((STATE_DIM, steps)) * 0.05
        vdir = rng.standard_normal((STATE_DIM, steps))
        flops = forward_flops(STATE_DIM, H, layers, steps)
        ref = bench_torch(model, h0, x0, A, p, steps, delta, vdir, repeats, budget)
        rows.append({"hidden": H, "label": "torch autograd", "build_s": 0.0, "flops_fwd": flops,
                     **{k: ref[k] for k in ("V_ms", "VG_ms", "J_ms", "Hv_ms")}})
        print(f"H={H} torch: V {ref['V_ms']:.2f} ms, V+grad {ref['VG_ms']:.2f} ms, J {ref['J_ms']:.2f} ms, "
              f"Hv {ref['Hv_ms']:.2f} ms", flush=True)
        for label, variant, unroll in cases:
            r = bench_casadi(model, variant, unroll, h0, x0, A, p, steps, delta, vdir, repeats, budget)
            err_v = abs(r["V"] - ref["V"]) / max(1.0, abs(ref["V"]))
            err_g = float(np.abs(r["grad"] - ref["grad"]).max() / max(1.0, np.abs(ref["grad"]).max()))
            row = {"hidden": H, "label": label, "variant": r["variant"], "build_s": r["build_s"],
                   "flops_fwd": flops, **{k: r[k] for k in ("V_ms", "VG_ms", "J_ms", "Hv_ms")},
                   "rel_err_V": err_v, "rel_err_grad": err_g}
            for k in ("VG_ms", "J_ms", "Hv_ms"):
                row[f"{k[:-3]}_vs_torch"] = None if r[k] is None else r[k] / ref[k]
            rows.append(row)
            print(f"H={H} {label}: build {r['build_s']:.2f} s, V {r['V_ms']:.2f} ms, V+grad {r['VG_ms']:.2f} ms "
                  f"({row['VG_vs_torch']:.2f}x torch), J {r['J_ms']:.2f} ms, Hv {r['Hv_ms'] or float('nan'):.2f} ms, "
                  f"err {err_g:.1e}", flush=True)
    return {"config": {"state_dim": STATE_DIM, "steps": steps, "num_layers": layers, "lambda": LAM,
                       "repeats": repeats, "budget_s_per_measure": budget, "dtype": "float64", "threads": 1},
            "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                        "cpus": os.cpu_count(), "loadavg_at_end": list(os.getloadavg())},
            "versions": {"casadi": ca.__version__, "torch": torch.__version__, "numpy": np.__version__},
            "rows": rows}


def markdown(res: dict) -> str:
    c = res["config"]
    lines = ["# GRU decoder export: CasADi variants vs torch autograd",
             "",
             f"state_dim {c['state_dim']}, T = {c['steps']} steps, {c['num_layers']} layer(s), float64, one thread, "
             f"medians of up to {c['repeats']} calls. V = |δ|² + λ|A s_T − p|², J = d(A s_T)/dδ (3 x T·D), "
             "Hv = one Hessian-vector product of V. Ratios are against torch in the same run "
             "(< 1: faster than torch). GFLOP/s = forward mat-vec FLOPs / time of V. ∇V err = max |∇V - ∇V_torch| "
             "/ max(1, max |∇V_torch|). Build = export + "
             "Function construction + first calls (incl. compilation).",
             "",
             f"casadi {res['versions']['casadi']}, torch {res['versions']['torch']}; "
             f"{res['machine']['processor']}, {res['machine']['cpus']} cpus, load average at end "
             f"{res['machine']['loadavg_at_end'][0]:.1f}",
             "",
             "| H | variant | MFLOP fwd | build s | V ms | V+∇V ms | J ms | Hv ms | V+∇V / torch | J / torch "
             "| Hv / torch | GFLOP/s (V) | ∇V err |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    def ratio(r: dict, k: str) -> str:
        return ("n/a" if r[k] is None else f"{r[k]:.2f}") if k in r else "1"

    for r in res["rows"]:
        err = f"{r['rel_err_grad']:.0e}" if "rel_err_grad" in r else "ref"
        lines.append(f"| {r['hidden']} | {r['label']} | {r['flops_fwd'] / 1e6:.1f} | {r['build_s']:.2f} | "
                     f"{r['V_ms']:.2f} | {r['VG_ms']:.2f} | {r['J_ms']:.2f} | "
                     f"{'n/a' if r['Hv_ms'] is None else format(r['Hv_ms'], '.2f')} | "
                     f"{ratio(r, 'VG_vs_torch')} | {ratio(r, 'J_vs_torch')} | {ratio(r, 'Hv_vs_torch')} | "
                     f"{r['flops_fwd'] / (r['V_ms'] * 1e6):.2f} | {err} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=RESULTS / "export.json")
    ap.add_argument("--markdown", type=Path, default=RESULTS / "export.md")
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--steps", type=int, default=24)
    ap.add_argument("--layers", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--budget", type=float, default=1.5, help="seconds per measurement before stopping early")
    ap.add_argument("--variants", nargs="+", default=[c[0] for c in CASES], help="subset of the case labels")
    ap.add_argument("--warm-kernel-cache", action="store_true",
                    help="reuse compiled kernels from $TRAJOPT_NLP_CACHE (default: a fresh folder, so the "
                         "build column includes gcc)")
    args = ap.parse_args(argv)
    if not args.warm_kernel_cache:
        os.environ["TRAJOPT_NLP_CACHE"] = tempfile.mkdtemp(prefix="bench_export_kernels_")
    cases = [c for c in CASES if c[0] in args.variants]
    res = run(args.hidden, args.steps, args.layers, args.repeats, args.budget, cases)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.markdown.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    md = markdown(res)
    args.markdown.write_text(md)
    print(md)


if __name__ == "__main__":
    main()

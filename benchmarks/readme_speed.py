"""Regenerate the README's Speed section from ``benchmarks/results/solvers.json``.

``python benchmarks/readme_speed.py`` rewrites the block between ``<!-- speed:begin -->`` and
``<!-- speed:end -->`` in README.md, so every speed number there comes from the committed results.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trajopt_nlp.benchmark import double_row

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- speed:begin -->", "<!-- speed:end -->"


def targets(out: dict) -> str:
    """Which of the speed targets (one prediction, online, batch, the exact-Hessian rows) this run meets."""
    pr, on, ba, sv = out["practical"], out["online"], out["batch"], out["solvers"]
    n = out["n_windows"]
    rows = [("one prediction ≤ 10 ms (0 failures, deviation ≤ 1 mm)", f"{pr['median_ms']:.1f} ms",
             pr["median_ms"] <= 10 and pr["failures"] == 0 and pr["max_key_joint_dev_mm"] <= 1),
            ("online ≤ 3 ms (deviation ≤ 1 mm)", f"{on['median_ms']:.1f} ms",
             on["median_ms"] <= 3 and on["max_key_joint_dev_mm"] <= 1),
            ("batch ≥ 3x", f"{ba['speedup']:.2f}x", ba["speedup"] >= 3)]
    rows += [(f"{k} solved in ≥ 18 of 20", f"{sv[k]['solved']}/{n}", sv[k]["solved"] >= 0.9 * n)
             for k in ("ipopt", "fatrop") if k in sv]
    met = [f"{what}: {val}" for what, val, ok in rows if ok]
    missed = [f"{what}: {val}" for what, val, ok in rows if not ok]
    return "; ".join(part for part in ("Targets met: " + ", ".join(met) if met else "",
                                         "missed: " + ", ".join(missed) if missed else "") if part)


def speed_section(out: dict) -> str:
    rows = ["| solver, tol 1e-6 on the first-order condition | median ms | iterations | solved | key-joint dev. max "
            "(mm) | speed-up vs torch-gauss-newton |", "| --- | --- | --- | --- | --- | --- |"]
    for name, r in out["solvers"].items():
        rows.append(f"| {name} | {r['median_ms']:.1f} | {r['iterations_median']:.0f} | "
                    f"{r['solved']}/{out['n_windows']} | {r['max_key_joint_dev_mm']:.3f} | "
                    f"{r.get('speedup_vs_torch-gauss-newton', float('nan')):.2f} |")
    pr, on, ba, pf = out["practical"], out["online"], out["batch"], out["profile"]
    gn, tgn = out["solvers"].get("gauss-newton"), out["solvers"].get("torch-gauss-newton")
    per_it = ""
    if gn and tgn:
        per_torch = tgn["median_ms"] / max(tgn["iterations_median"], 1)
        ratio = per_torch / (gn["median_ms"] / max(gn["iterations_median"], 1))
        per_it = (f" The CasADi Gauss–Newton takes {gn['iterations_median']:.0f} iterations (median), the torch one "
                  f"{tgn['iterations_median']:.0f}; per iteration the CasADi one is {ratio:.1f}x faster.")
    lines = [
        f"`benchmarks/results/solvers.md` (one run, one thread, {out['n_windows']} test windows, 1 s observed and 1 s "
        f"predicted, the default metric and λ = {out['lambda']:g}):", "", *rows, "",
        "Key-joint deviation: the largest distance over every key joint and step from the same window solved to tol "
        f"1e-9.{per_it} One iterate (residual, Jacobian, key joints, the Gauss–Newton step; one call, timed "
        f"alone) costs {pf['iterate_ms']:.2f} ms.", "",
        "The predictor's default (practical stop), same windows and run:", "",
        "| | solver median ms | p90 ms | whole predict, median ms | iterations | key-joint dev. max (mm) | failures |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| one prediction | {pr['median_ms']:.1f} | {pr['p90_ms']:.1f} | {pr['predict_median_ms']:.1f} | "
        f"{pr['iterations_median']:.0f} | {pr['max_key_joint_dev_mm']:.2f} | {pr['failures']} |",
        *([f"| one prediction, without the last-step trial (the previous default; interleaved, same run) | "
           f"{nt['median_ms']:.1f} | {nt['p90_ms']:.1f} | | {nt['iterations_median']:.0f} | "
           f"{nt['max_key_joint_dev_mm']:.2f} | {nt['failures']} |"] if (nt := pr.get("without_last_step_trial"))
          else []),
        *double_row("one prediction in float64 (`precision=\"double\"`; interleaved, same run)", pr, 2),
        f"| online, warm-started ({on['updates']} updates of {on['clips']} clips, each clip's back to back) | "
        f"{on['median_ms']:.1f} | {on['p90_ms']:.1f} | {on['predict_median_ms']:.1f} | "
        f"{on['iterations_median']:.0f} | {on['max_key_joint_dev_mm']:.2f} | {on['failures']} |",
        *([f"| online, each update's least time over its stream and two replays of it (the same iterations; a "
           f"measure of this shared machine's noise, not the headline) | {b['median_ms']:.1f} | {b['p90_ms']:.1f} "
           "| | | | |"] if (b := on.get("best_of_3")) else []),
        *double_row("online in float64 (the same streams, after them)", on, 2),
        *([f"| online, each update after a tol-1e-9 reference solve (caches cold; how it was measured before) | "
           f"{c['median_ms']:.1f} | {c['p90_ms']:.1f} | | {c['iterations_median']:.0f} | "
           f"{c['max_key_joint_dev_mm']:.2f} | {c['failures']} |"] if (c := on.get("caches_cold")) else []), "",
        *([f"The default solve takes the decoder's weight products in float32 (one iterate "
           f"{pf['iterate_single_ms']:.2f} ms against {pf['iterate_ms']:.2f}); the float64 rows are the same solves "
           "with `precision=\"double\"`.",
           ""] if "iterate_single_ms" in pf else []),
        f"- `predict_batch` of {ba['n']} windows: {ba['ms_per_prediction']:.1f} ms per prediction against "
        f"{ba['sequential_ms_per_prediction']:.1f} ms one at a time ({ba['speedup']:.2f}x), the same predictions to "
        f"{ba['max_key_joint_dev_mm_vs_sequential']:.2f} mm.",
        f"- {targets(out)}; where the time goes is in `docs/experiments.md`.",
        *[f"- Not in the table, `{k}`: {v}." for k, v in out.get("excluded", {}).items()],
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/readme_speed.py",
                                description="Rewrite the README's Speed section (between its speed markers) from "
                                            "benchmarks/results/solvers.json.")
    p.add_argument("--check", action="store_true", help="only say whether the README matches the file (exit 1 if not)")
    args = p.parse_args(argv)
    out = json.loads((ROOT / "benchmarks/results/solvers.json").read_text())
    readme = ROOT / "README.md"
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        print(f"README.md has no {BEGIN} ... {END} block", file=sys.stderr)
        return 2
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + BEGIN + "\n" + speed_section(out) + "\n" + END + tail
    if args.check:
        same = new == text
        print("README.md: the Speed section " + ("matches" if same else "differs from")
              + " benchmarks/results/solvers.json")
        return 0 if same else 1
    readme.write_text(new)
    print("README.md: Speed section regenerated from benchmarks/results/solvers.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Export the trained GRU decoder to CasADi, for NLPs over the additive inputs δ.

The decoder of :class:`~trajopt_nlp.model.MotionGRU` (``model.cells``, ``model.out``; any
``num_layers >= 1``) becomes a symbolic CasADi graph with float64 constant weights:

* ``step``: ``(x_n [D], h [L*H]) -> (x_next_n [D], h_next [L*H])``, exactly ``torch.nn.GRUCell``
  (gate rows r, z, n; ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``;
  ``h' = (1 - z) * n + z * h``), stacked layer-major, then ``x_next = x + c ⊙ (W_out h_top + b_out)``
  (c: the model's per-DOF ``out_scale``). δ is added outside: ``x̃_k = x_next + δ_k``.
* With a velocity-residual model (``cfg.residual`` ``"velocity"`` or ``"damped"``) the recurrent
  vector ``h`` is ``[hidden states; x_prev]`` (size :attr:`GRUWeights.carry_size`) and
  ``x_next = x + α ⊙ (x - x_prev) + c ⊙ (W_out h_top + b_out)`` (α = 1 for ``"velocity"``, the
  learned per-DOF damping for ``"damped"``).
* ``rollout(T)``: ``(h0 [L*H], x0_n [D], delta_n [D x T]) -> S_n [D x T]`` (the s̃_k in network
  coordinates: the normalised state is ``S_n + offset``, see :meth:`MotionGRU.prepare`).

Variants (all exact: same equations, derivatives are CasADi AD or the exact adjoint of a
constant linear map; they differ only in how the dense mat-vecs and their derivatives run):

* ``"mx"``: MX graph, ``ca.DM`` weights, CasADi's reference dense product, ``mapaccum`` (the
  plain-CasADi reference the other two are tested against).
* ``"blas"``: every ``W @ X`` is a call to a small Function using the BLASFEO kernel
  (``ca.mtimes(..., "blasfeo")``) whose forward/reverse derivatives, for 1..8 directions, are
  pre-seeded in its ``cache`` as the same kind of Function for ``W`` / ``Wᵀ`` applied to all
  seeds at once (one mat-mat instead of one mat-vec per direction, and no per-call transpose of
  the constant). Anything else (more directions, third derivatives) falls back to a
  ``custom_jacobian`` (the constant ``W``), so every order stays exact. The rollout is unrolled
  inline (no per-step call node: the reverse sweep of ``mapaccum`` re-runs each step's forward).
* ``"kernel"`` (default): as ``"blas"``, but the mat-mat bodies are C kernels generated here and
  compiled once per model with gcc ``-O3 -march=native`` (cached on disk by content hash), loaded
  with ``ca.external``. Falls back to ``"blas"`` with a warning when no C compiler works.

With "kernel", :meth:`CasadiGRU.first_order_rollout` is the *fused* rollout: each step (products,
gates, output) is one C function and its adjoint for 1..8 directions another, which reads the gates
the forward kept and multiplies several seeds by a register-blocked kernel; tanh is a branch-free
polynomial (within 4e-16 of libm's) so the gate loops vectorise. The rollout of a horizon is one C
call of those steps in a loop, and its reverse sweep one more (one library per horizon, cached on disk
like the others). It has first derivatives only (reverse mode), so it serves the Functions a
first-order solver evaluates per iterate (:class:`~trajopt_nlp.nlp.GoalNLP` inlines it there, so the
reverse sweep reads the graph's own forward values); everything that needs second derivatives uses
:meth:`CasadiGRU.rollout`. Its timing is the "kernel/fused" row of benchmarks/results/export.md.

Measured (``python -m benchmarks.bench_export``, D=62, T=24, 1 layer, float64, one thread, medians
on this noisy 2-core machine, where ratios move by up to 2x between runs; full table in
benchmarks/results/export.md). V+∇V in ms, torch autograd in the same run in brackets:

    H     mx   blas  kernel   (torch)   kernel: J(3xN)  Hv   GFLOP/s fwd
    64   3.8    1.3    0.54   (11.4)            0.60   1.3   5.8
    128 12.8    3.1    1.2     (7.8)            1.2    2.8   8.6
    256 64.3   27.6    6.7    (25.8)            6.5   15.8   5.5
    512    -    150   19.1    (89.8)           21.0   43.6   (an earlier, separate run)

Why: CasADi's reference dense product runs at 1.3-2 GFLOP/s here (numpy's OpenBLAS at ~13), its
reverse mode transposes the constant on every call, and ``mapaccum``'s reverse re-runs each step's
forward. Inline unrolling vs ``mapaccum`` for "kernel": V+∇V 6.7 vs 6.9 ms, Hv 15.8 vs 22.9 ms at
H=256. Hence the default "kernel": 4-21x faster than torch for V+∇V, 2-16x for the Gauss-Newton
Jacobian and 9-69x for Hessian-vector products.

Dropped after measuring (the same benchmark, before they were removed): ``expand()``-ing the step to
SX (one VM instruction per multiply-add: 1.9-10x slower than torch for V+∇V, last or next to last on
every measure), CasADi's MX ``jit`` of the step and its derivatives (gcc on the generated code: 7-74 %
faster than "mx", but 1.03-20x slower than "blas" and 1.9-45x slower than "kernel" on every measure,
with the longest builds), and SX + jit (18 s + 120 s of gcc at H=64 for no gain over "mx"). Neither
was the fastest on any measure at any hidden size.

Trade-offs of "kernel": needs a C compiler at export time (~1 s per model with the weights
embedded by ``.incbin``, C literals as fallback; cached on disk by content hash, see
``$TRAJOPT_NLP_CACHE``); the step cannot be ``expand()``-ed to SX or code-generated as a whole
(externals). Derivative requests beyond the cached ones (more than 8 reverse directions at once,
third order) take the exact but slow ``custom_jacobian`` route. "blas" needs nothing extra and is
the fallback; it is 2-4x slower than "kernel" (the BLASFEO product in casadi's build runs at
1.3-3.4 GFLOP/s here, the generated kernel at 5.5-8.6; numpy's OpenBLAS at ~13).
"""

from __future__ import annotations

import copy
import hashlib
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np
import torch

from trajopt_nlp.model import MotionGRU
from trajopt_nlp.native import CBuild as _C

VARIANTS = ("mx", "blas", "kernel")
#: the arithmetic of the fused step's weight products (:meth:`CasadiGRU.first_order_rollout`)
PRECISIONS = ("double", "single")
#: the relative rounding level of an objective V computed through a rollout of that precision, below which a
#: solver counts a change of V as none: float64's products round at ~1e-16; float32's inputs and accumulators at
#: ~6e-8, which the rollout and the goal term (λ = 1e5 times the residual) amplify (tests/test_precision.py measures
#: the scatter of V under perturbations far below a step and checks it stays below this level)
OBJECTIVE_ROUNDING = {"double": 1e-13, "single": 1e-6}
DEFAULT_VARIANT = "kernel"
CACHED_DIRECTIONS = 8  # forward/reverse direction counts 1..8 get dedicated (mat-mat) derivatives

Num = np.ndarray | ca.DM | ca.MX | ca.SX


# -- weights ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GRUWeights:
    """The decoder's parameters and normalisation as float64 numpy arrays (torch layout)."""

    w_ih: tuple[np.ndarray, ...]  # per layer [3H, D or H], rows r, z, n
    w_hh: tuple[np.ndarray, ...]  # per layer [3H, H]
    b_ih: tuple[np.ndarray, ...]
    b_hh: tuple[np.ndarray, ...]
    w_out: np.ndarray  # [D, H]
    b_out: np.ndarray  # [D]
    out_scale: np.ndarray  # [D], c in x_next = x + c ⊙ (W_out h + b_out)
    mean: np.ndarray  # [D]
    std: np.ndarray  # [D]
    damping: np.ndarray | None = None  # [D] α of a velocity residual: x_next = x + α ⊙ (x - x_prev) + c ⊙ (...)

    @property
    def velocity(self) -> bool:
        """Whether the step carries x_prev (velocity or damped residual)."""
        return self.damping is not None

    @classmethod
    def from_model(cls, model: MotionGRU) -> GRUWeights:
        def f64(t: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(t.detach().cpu().to(torch.float64).numpy())

        cells = list(model.cells)
        if not cells:
            raise ValueError("model has no decoder cells")
        scale = getattr(model, "out_scale", None)
        scale = np.ones(model.cfg.state_dim) if scale is None else f64(scale)
        alpha = model.damping() if hasattr(model, "damping") else None
        return cls(tuple(f64(c.weight_ih) for c in cells), tuple(f64(c.weight_hh) for c in cells),
                   tuple(f64(c.bias_ih) for c in cells), tuple(f64(c.bias_hh) for c in cells),
                   f64(model.out.weight), f64(model.out.bias), scale, f64(model.mean), f64(model.std),
                   None if alpha is None else f64(alpha))

    @property
    def state_dim(self) -> int:
        return int(self.w_out.shape[0])

    @property
    def hidden_size(self) -> int:
        return int(self.w_hh[0].shape[1])

    @property
    def num_layers(self) -> int:
        return len(self.w_hh)

    @property
    def carry_size(self) -> int:
        """Size of the step's recurrent vector: the GRU hidden states, plus x_prev for a velocity residual."""
        return self.num_layers * self.hidden_size + (self.state_dim if self.velocity else 0)

    def matrices(self) -> dict[str, np.ndarray]:
        """The dense matrices the step multiplies with, by name."""
        mats = {f"ih{i}": w for i, w in enumerate(self.w_ih)}
        mats.update({f"hh{i}": w for i, w in enumerate(self.w_hh)})
        mats["out"] = self.w_out
        return mats

    def digest(self) -> str:
        h = hashlib.sha256()
        for name, w in sorted(self.matrices().items()):
            h.update(name.encode())
            h.update(np.ascontiguousarray(w).tobytes())
        return h.hexdigest()[:16]


def _sigmoid(a: ca.MX | ca.SX) -> ca.MX | ca.SX:
    """σ(a) as 0.5 (1 + tanh(a/2)): no exp overflow, so its derivatives stay finite for any a."""
    return 0.5 * (1 + ca.tanh(0.5 * a))


def _gru_step_expr(w: GRUWeights, x: ca.MX | ca.SX, h: ca.MX | ca.SX,
                   matvec: Callable[[str, ca.MX | ca.SX], ca.MX | ca.SX]) -> tuple:
    """Symbolic decoder step (x_n, h) -> (x_next_n, h_next); ``matvec(name, v)`` is ``W_name @ v``."""
    H = w.hidden_size
    LH = w.num_layers * H
    inp, hs = x, []
    for i in range(w.num_layers):
        hi = h[i * H:(i + 1) * H]
        gi = matvec(f"ih{i}", inp) + ca.DM(w.b_ih[i])
        gh = matvec(f"hh{i}", hi) + ca.DM(w.b_hh[i])
        r = _sigmoid(gi[:H] + gh[:H])
        z = _sigmoid(gi[H:2 * H] + gh[H:2 * H])
        n = ca.tanh(gi[2 * H:] + r * gh[2 * H:])  # b_hn inside the reset product, as torch
        hi = (1 - z) * n + z * hi
        hs.append(hi)
        inp = hi
    out = ca.DM(w.out_scale) * (matvec("out", inp) + ca.DM(w.b_out))
    if w.velocity:  # the recurrent vector carries x_prev after the hidden states
        x_prev = h[LH:]
        return x + ca.DM(w.damping) * (x - x_prev) + out, ca.vertcat(*hs, x)
    x_next = x + out  # torch's order of operations
    return x_next, ca.vertcat(*hs)


# -- linear maps with exact, cheap derivatives ------------------------------------------------
_C_HEADER = r"""
#define casadi_int long long int
#define EXPORT __attribute__((visibility("default")))
/* Y[:, c] (+)= W X[:, c], c < w; W m x n column-major; X, Y with leading dimensions ldx, ldy */
/* noinline: one compiled copy for all the wrappers below (inlining them multiplies gcc's time) */
__attribute__((noinline)) static void gemm_ld(const double* W, casadi_int m, casadi_int n, const double* X,
                                              casadi_int ldx, casadi_int w, double* Y, casadi_int ldy, int acc) {
  /* columns in chunks of 8 (a chunk of Y stays in L1), W's columns streamed 4 at a time once per chunk */
  casadi_int i, j, c, c0, c1;
  if (!acc) for (c = 0; c < w; ++c) for (i = 0; i < m; ++i) Y[c * ldy + i] = 0;
  for (c0 = 0; c0 < w; c0 += 8) {
    c1 = c0 + 8 < w ? c0 + 8 : w;
    for (j = 0; j + 4 <= n; j += 4) {
      const double *w0 = W + j * m, *w1 = w0 + m, *w2 = w1 + m, *w3 = w2 + m;
      for (c = c0; c < c1; ++c) {
        const double* xc = X + c * ldx + j;
        const double x0 = xc[0], x1 = xc[1], x2 = xc[2], x3 = xc[3];
        double* yc = Y + c * ldy;
        for (i = 0; i < m; ++i) yc[i] += w0[i] * x0 + w1[i] * x1 + w2[i] * x2 + w3[i] * x3;
      }
    }
    for (; j < n; ++j) {
      const double* w0 = W + j * m;
      for (c = c0; c < c1; ++c) {
        const double x0 = X[c * ldx + j];
        double* yc = Y + c * ldy;
        for (i = 0; i < m; ++i) yc[i] += w0[i] * x0;
      }
    }
  }
}
/* Y[m x w] = W[m x n] X[n x w], all column-major (the LINMAP kernels) */
static void gemm(const double* W, casadi_int m, casadi_int n, const double* X, casadi_int w, double* Y) {
  gemm_ld(W, m, n, X, n, w, Y, m, 0);
}
#define LINMAP(NAME, WARR, M, N, WIDTH) \
static const casadi_int NAME##_spi[3] = {N, WIDTH, 1}; \
static const casadi_int NAME##_spo[3] = {M, WIDTH, 1}; \
EXPORT int NAME(const double** arg, double** res, casadi_int* iw, double* w, int mem) { \
  casadi_int i; \
  if (!res[0]) return 0; \
  if (!arg[0]) { for (i = 0; i < (M) * (WIDTH); ++i) res[0][i] = 0; return 0; } \
  gemm(WARR, M, N, arg[0], WIDTH, res[0]); return 0; } \
EXPORT casadi_int NAME##_n_in(void) { return 1; } \
EXPORT casadi_int NAME##_n_out(void) { return 1; } \
EXPORT const casadi_int* NAME##_sparsity_in(casadi_int i) { return i == 0 ? NAME##_spi : 0; } \
EXPORT const casadi_int* NAME##_sparsity_out(casadi_int i) { return i == 0 ? NAME##_spo : 0; } \
EXPORT int NAME##_work(casadi_int* a, casadi_int* r, casadi_int* iw, casadi_int* w) { \
  if (a) *a = 1; if (r) *r = 1; if (iw) *iw = 0; if (w) *w = 0; return 0; }
"""


def _build_with_weights(source: Callable[[bool], tuple[str, dict[str, bytes]]]) -> Path:
    """Compile ``source(binary)`` with the weights embedded as binary (.incbin: gcc parses nothing), else as C
    literals (a toolchain without .incbin)."""
    try:
        return _C.build(*source(True))
    except RuntimeError:
        return _C.build(*source(False))


class _LinearMaps:
    """``X -> W X`` for the step's constant matrices, as CasADi Functions with fast exact derivatives.

    Node ``(W, width, order)``: body ``W X`` (BLASFEO or a compiled C kernel); for width 1 and
    order > 0 its ``cache`` holds ``fwd{m}`` = node ``(W, m, order-1)`` and ``adj{m}`` = node
    ``(Wᵀ, m, order-1)`` for m = 1..CACHED_DIRECTIONS (``max_num_dir`` splits longer forward
    batches into cached ones). Everything else goes through ``custom_jacobian`` = ``blockdiag(W)``,
    a constant, so derivatives of any order exist and are exact.
    """

    def __init__(self, mats: dict[str, np.ndarray], backend: str, tag: str, order: int = 2) -> None:
        if backend not in ("blas", "kernel"):
            raise ValueError(backend)
        self.backend, self.tag, self.order = backend, tag, order
        self.shapes = {k: w.shape for k, w in mats.items()}
        self._const = {}
        for k, w in mats.items():
            self._const[(k, False)] = ca.MX(ca.DM(w))
            self._const[(k, True)] = ca.MX(ca.DM(np.ascontiguousarray(w.T)))
        self._nodes: dict[tuple, ca.Function] = {}
        self._lib: Path | None = None
        if backend == "kernel":
            self._lib = _build_with_weights(lambda binary: self._c_source(mats, binary))

    def _c_source(self, mats: dict[str, np.ndarray], binary: bool,
                  wrappers: bool = True) -> tuple[str, dict[str, bytes]]:
        """The weights as C arrays (``binary``: embedded by .incbin), and with ``wrappers`` the LINMAP Functions of
        each product (the fused rollout's libraries take the arrays alone: fewer functions, a faster build)."""
        parts, blobs = [_C_HEADER], {}
        for k, w in mats.items():
            for trans, arr in ((False, w), (True, w.T)):
                m, n = arr.shape
                cname = self._cname(k, trans)
                data = np.asarray(arr, dtype="<f8").ravel(order="F")
                if binary:
                    blobs[f"{cname}.bin"] = data.tobytes()
                    parts.append(f'__asm__(".section .rodata\\n.balign 64\\n{cname}:\\n'
                                 f'.incbin \\"@DIR@/{cname}.bin\\"\\n.previous\\n");')
                    parts.append(f'extern const double {cname}[{m * n}] __asm__("{cname}") '
                                 '__attribute__((visibility("hidden")));')
                else:
                    lits = ",".join(float(v).hex() for v in data)
                    parts.append(f"static const double {cname}[{m * n}] = {{{lits}}};")
                if wrappers:
                    parts += [f"LINMAP({self._fname(k, trans, width)}, {cname}, {m}, {n}, {width})"
                              for width in range(1, CACHED_DIRECTIONS + 1)]
        return "\n".join(parts) + "\n", blobs

    def _cname(self, key: str, trans: bool) -> str:
        return f"W_{key}{'T' if trans else ''}"

    def _fname(self, key: str, trans: bool, width: int) -> str:
        return f"{self.tag}_{key}{'T' if trans else ''}_w{width}"

    def _body(self, key: str, trans: bool, width: int, x: ca.MX, jac: ca.Function) -> ca.MX:
        if self.backend == "kernel" and width <= CACHED_DIRECTIONS:
            name = self._fname(key, trans, width)
            ext = ca.external(name, str(self._lib))  # no derivatives of its own, so wrap it in a
            xi = ca.MX.sym("i0", x.sparsity())       # Function that differentiates via the Jacobian
            jac = ca.Function(f"jac_{name}_d", jac.mx_in(), jac.call(jac.mx_in()), jac.name_in(),
                              jac.name_out())
            opts = {"custom_jacobian": jac, "jac_penalty": 0, "enable_forward": False,
                    "enable_reverse": False, "never_inline": True}
            return ca.Function(f"{name}_d", [xi], [ext(xi)], ["i0"], ["o0"], opts)(x)
        return ca.mtimes(self._const[(key, trans)], x, "blasfeo")

    def node(self, key: str, trans: bool = False, width: int = 1, order: int | None = None) -> ca.Function:
        order = self.order if order is None else order
        if width > 1:
            order = 0
        nk = (key, trans, width, order)
        if nk in self._nodes:
            return self._nodes[nk]
        m, n = self.shapes[key][::-1] if trans else self.shapes[key]
        name = f"{self._fname(key, trans, width)}_o{order}"
        x = ca.MX.sym("i0", n, width)
        xj, oj = ca.MX.sym("i0", n, width), ca.MX.sym("out_o0", m, width)
        blk = ca.diagcat(*([self._const[(key, trans)]] * width))
        jac = ca.Function(f"jac_{name}", [xj, oj], [blk], ["i0", "out_o0"], ["jac_o0_i0"])
        cache = {}
        if order > 0:
            for d in range(1, CACHED_DIRECTIONS + 1):
                xi, o = ca.MX.sym("i0", n, width), ca.MX.sym("out_o0", ca.Sparsity(m, width))
                sf = ca.MX.sym("fwd_i0", n, width * d)
                fn = f"fwd{d}_{name}"
                cache[fn] = ca.Function(fn, [xi, o, sf], [self.node(key, trans, width * d, order - 1)(sf)],
                                        ["i0", "out_o0", "fwd_i0"], ["fwd_o0"])
                sa = ca.MX.sym("adj_o0", m, width * d)
                fn = f"adj{d}_{name}"
                cache[fn] = ca.Function(fn, [xi, o, sa], [self.node(key, not trans, width * d, order - 1)(sa)],
                                        ["i0", "out_o0", "adj_o0"], ["adj_i0"])
        opts = {"cache": cache, "custom_jacobian": jac, "jac_penalty": -1,
                "max_num_dir": CACHED_DIRECTIONS}
        f = ca.Function(name, [x], [self._body(key, trans, width, x, jac)], ["i0"], ["o0"], opts)
        self._nodes[nk] = f
        return f

    def __call__(self, key: str, v: ca.MX) -> ca.MX:
        return self.node(key)(v)


# -- the fused step: one C function per step and one per adjoint sweep, looped over a horizon in one call --
_FUSED_C = r"""
typedef double v8 __attribute__((vector_size(64)));
@MK_COLS@
/* the kernel FN for the cw columns at y, cw a compile-time constant in each branch */
#define MK_DISPATCH(FN, LDW) \
  switch (cw) { \
    case 4: FN(W, m, LDW, n, xs, 4, y, ldy, acc); break; \
    case 3: FN(W, m, LDW, n, xs, 3, y, ldy, acc); break; \
    case 2: FN(W, m, LDW, n, xs, 2, y, ldy, acc); break; \
    default: FN(W, m, LDW, n, xs, 1, y, ldy, acc); break; \
  }
#if FSINGLE
/* single precision products (precision="single"): the weights as float copies, each product's input columns
   rounded to float, float accumulators (twice the lanes of double), results added in double; everything else
   (gates, states, adjoint seeds) stays double */
typedef float f16 __attribute__((vector_size(64)));
@MKF_COLS@
typedef float fw_t;
#define FLANES 16
#else
typedef double fw_t;
#define FLANES 8
#endif
/* the weights as copies of the products' type made when the library loads, each column padded with zero rows to
   FPAD(m) (whole blocks of 2 x FLANES rows of the kernel) and 64-byte aligned: every row of a product is then in a
   full block and every vector load is aligned (measured on the float 62 x 384 product of the adjoint: its tail
   rows, strided loads, took 3.4x the time of the same product padded to 64 rows) */
#define FPAD(m) (((m) + 2 * FLANES - 1) / (2 * FLANES) * (2 * FLANES))
#define FMAXD (FH > FD ? FH : FD)
#define FALIGN __attribute__((aligned(64)))
static fw_t FF_ih[FL][FPAD(3 * FH) * FMAXD] FALIGN, FF_ihT[FL][FPAD(FMAXD) * 3 * FH] FALIGN;
static fw_t FF_hh[FL][FPAD(3 * FH) * FH] FALIGN, FF_hhT[FL][FPAD(FH) * 3 * FH] FALIGN;
static fw_t FF_out[FPAD(FD) * FH] FALIGN, FF_outT[FPAD(FH) * FD] FALIGN;
/* dst (FPAD(m) x n, zero-initialised) = src (m x n), both column-major */
static void fused_pad_copy(fw_t* dst, const double* src, casadi_int m, casadi_int n) {
  casadi_int i, j;
  for (j = 0; j < n; ++j) for (i = 0; i < m; ++i) dst[j * FPAD(m) + i] = (fw_t)src[j * m + i];
}
__attribute__((constructor)) static void fused_weights(void) {
  casadi_int l;
  for (l = 0; l < FL; ++l) {
    const casadi_int nin = l == 0 ? FD : FH;
    fused_pad_copy(FF_ih[l], FW_ih[l], 3 * FH, nin);
    fused_pad_copy(FF_ihT[l], FW_ihT[l], nin, 3 * FH);
    fused_pad_copy(FF_hh[l], FW_hh[l], 3 * FH, FH);
    fused_pad_copy(FF_hhT[l], FW_hhT[l], FH, 3 * FH);
  }
  fused_pad_copy(FF_out, FW_out, FD, FH);
  fused_pad_copy(FF_outT, FW_outT, FH, FD);
}
/* Y (+)= W X for w columns of X (ldx apart) and Y (ldy apart), W a padded copy of m x n: the register-blocked
   kernel on blocks of 4 columns (float: each block's inputs rounded to float first) */
#define FMAXN (3 * FH > FD ? 3 * FH : FD)
static void fprod(const fw_t* W, casadi_int m, casadi_int n, const double* X, casadi_int ldx,
                  casadi_int w, double* Y, casadi_int ldy, int acc) {
  const fw_t* xs[4];
  casadi_int c0, c;
#if FSINGLE
  float xf[4][FMAXN];
  casadi_int j;
#endif
  for (c0 = 0; c0 < w; c0 += 4) {
    const casadi_int cw = w - c0 < 4 ? w - c0 : 4;
    double* y = Y + c0 * ldy;
    for (c = 0; c < 4; ++c) {
#if FSINGLE
      if (c < cw) for (j = 0; j < n; ++j) xf[c][j] = (float)X[(c0 + c) * ldx + j];
      xs[c] = xf[c < cw ? c : 0];
#else
      xs[c] = X + (c0 + (c < cw ? c : 0)) * ldx;
#endif
    }
#if FSINGLE
    MK_DISPATCH(mkf_cols, FPAD(m))
#else
    MK_DISPATCH(mk_cols, FPAD(m))
#endif
  }
}
/* exp(x) for |x| <= 80: x = n ln2 + r (Cody-Waite), exp(r) by its Taylor polynomial to degree 13 (|r| <= ln2/2,
   truncation < 5e-18), times 2^n by adding n to the exponent bits; branch-free, so the gate loops vectorize
   (libm's tanh is a scalar call, ~9 ns here, about a quarter of a step's forward time) */
static inline double fexp(double x) {
  const double shift = 0x1.8p52;
  double t = x * 0x1.71547652b82fep0 + shift, n = t - shift;
  double r = (x - n * 0x1.62e42fefa3800p-1) - n * 0x1.ef35793c76730p-45, p = 1.0 / 6227020800.0, y;
  long long tb, pb;
  p = p * r + 1.0 / 479001600.0; p = p * r + 1.0 / 39916800.0; p = p * r + 1.0 / 3628800.0;
  p = p * r + 1.0 / 362880.0; p = p * r + 1.0 / 40320.0; p = p * r + 1.0 / 5040.0; p = p * r + 1.0 / 720.0;
  p = p * r + 1.0 / 120.0; p = p * r + 1.0 / 24.0; p = p * r + 1.0 / 6.0; p = p * r + 0.5; p = p * r + 1.0;
  p = p * r + 1.0;
  __builtin_memcpy(&tb, &t, 8); __builtin_memcpy(&pb, &p, 8);
  pb += (long long)((unsigned long long)tb << 52);
  __builtin_memcpy(&y, &pb, 8);
  return y;
}
/* tanh(a) = 1 - 2 / (exp(2a) + 1): within 4e-16 of libm's for every a (tested), ±1 beyond |a| = 20, NaN kept */
static inline double ftanh(double a) {
  double x = 2 * a, y;
  x = x > 40 ? 40 : x;
  x = x < -40 ? -40 : x;
  y = 1 - 2 / (fexp(x) + 1);
  return a == a ? y : a;
}
static inline double sig(double a) { return 0.5 * (1 + ftanh(0.5 * a)); }

/* the same on 8 lanes at once (GCC vector extensions, as the products: one 512-bit register, or two 256-bit ones),
   lane for lane the arithmetic of fexp and ftanh; the gate loops below run on these, since the compiler's own
   vectorisation of the scalar loop used half the width and versioned it for aliasing */
typedef long long v8i __attribute__((vector_size(64)));
typedef unsigned long long v8u __attribute__((vector_size(64)));
static inline v8 vload(const double* p) { v8 v; __builtin_memcpy(&v, p, sizeof v); return v; }
static inline void vstore(double* p, v8 v) { __builtin_memcpy(p, &v, sizeof v); }
static inline v8 vsel(v8i m, v8 a, v8 b) { return (v8)(((v8i)a & m) | ((v8i)b & ~m)); }  /* m ? a : b */
static inline v8 vexp(v8 x) {
  const v8 shift = x * 0 + 0x1.8p52;
  v8 t = x * 0x1.71547652b82fep0 + shift, n = t - shift;
  v8 r = (x - n * 0x1.62e42fefa3800p-1) - n * 0x1.ef35793c76730p-45, p = r * 0 + 1.0 / 6227020800.0;
  p = p * r + 1.0 / 479001600.0; p = p * r + 1.0 / 39916800.0; p = p * r + 1.0 / 3628800.0;
  p = p * r + 1.0 / 362880.0; p = p * r + 1.0 / 40320.0; p = p * r + 1.0 / 5040.0; p = p * r + 1.0 / 720.0;
  p = p * r + 1.0 / 120.0; p = p * r + 1.0 / 24.0; p = p * r + 1.0 / 6.0; p = p * r + 0.5; p = p * r + 1.0;
  p = p * r + 1.0;
  return (v8)((v8u)p + ((v8u)t << 52));
}
static inline v8 vtanh(v8 a) {
  v8 x = 2 * a, y;
  x = vsel(x > 40, x * 0 + 40, x);
  x = vsel(x < -40, x * 0 - 40, x);
  y = 1 - 2 / (vexp(x) + 1);
  return vsel(a == a, y, a);
}
static inline v8 vsig(v8 a) { return 0.5 * (1 + vtanh(0.5 * a)); }

/* the forward's intermediates (aux), per ncol columns */
#define FUSED_AUX(NCOL) (FL * 8 * FH * (NCOL) + FD * (NCOL))
/* forward of ncol columns (x D x ncol, h C x ncol in; xn, hn out; none NULL: the rollout passes zeros); the
   intermediates of layer l go to ws + l * 8 H ncol, where the adjoint reads them:
   G [r; z; n] (3H), GH (3H: W_hh h + b_hh), HP (H: the layer's previous hidden state), HN (H) */
static void fused_forward(const double* x, const double* h, casadi_int ncol, double* xn, double* hn, double* ws) {
  casadi_int l, c, i;
  for (l = 0; l < FL; ++l) {
    double *G = ws + l * 8 * FH * ncol, *GH = G + 3 * FH * ncol, *HP = GH + 3 * FH * ncol, *HN = HP + FH * ncol;
    const double* inp = l == 0 ? x : ws + (l - 1) * 8 * FH * ncol + 7 * FH * ncol;
    casadi_int nin = l == 0 ? FD : FH, ldi = l == 0 ? FD : FH;
    for (c = 0; c < ncol; ++c) for (i = 0; i < FH; ++i) HP[c * FH + i] = h[c * FC + l * FH + i];
    fprod(FF_ih[l], 3 * FH, nin, inp, ldi, ncol, G, 3 * FH, 0);
    fprod(FF_hh[l], 3 * FH, FH, HP, FH, ncol, GH, 3 * FH, 0);
    for (c = 0; c < ncol; ++c) {
      double *g = G + c * 3 * FH, *gh = GH + c * 3 * FH, *hp = HP + c * FH, *hnew = HN + c * FH;
      const double *bi = FB_ih[l], *bh = FB_hh[l];
      for (i = 0; i < 3 * FH; ++i) { g[i] += bi[i]; gh[i] += bh[i]; }
      for (i = 0; i + 8 <= FH; i += 8) {
        v8 r = vsig(vload(g + i) + vload(gh + i)), z = vsig(vload(g + FH + i) + vload(gh + FH + i));
        v8 n = vtanh(vload(g + 2 * FH + i) + r * vload(gh + 2 * FH + i));
        vstore(g + i, r); vstore(g + FH + i, z); vstore(g + 2 * FH + i, n);
        vstore(hnew + i, (1 - z) * n + z * vload(hp + i));
      }
      for (; i < FH; ++i) {
        double r = sig(g[i] + gh[i]), z = sig(g[FH + i] + gh[FH + i]);
        double n = ftanh(g[2 * FH + i] + r * gh[2 * FH + i]);
        g[i] = r; g[FH + i] = z; g[2 * FH + i] = n;
        hnew[i] = (1 - z) * n + z * hp[i];
      }
    }
  }
  {
    const double* top = ws + (FL - 1) * 8 * FH * ncol + 7 * FH * ncol;
    double* y = ws + FL * 8 * FH * ncol;
    fprod(FF_out, FD, FH, top, FH, ncol, y, FD, 0);
    for (c = 0; c < ncol; ++c) {
      for (i = 0; i < FD; ++i) {
        double xi = x[c * FD + i], out = FC_out[i] * (y[c * FD + i] + FB_out[i]);
#if FVEL
        xn[c * FD + i] = xi + FALPHA[i] * (xi - h[c * FC + FL * FH + i]) + out;
        hn[c * FC + FL * FH + i] = xi;
#else
        xn[c * FD + i] = xi + out;
#endif
      }
      for (l = 0; l < FL; ++l) for (i = 0; i < FH; ++i)
        hn[c * FC + l * FH + i] = ws[l * 8 * FH * ncol + 7 * FH * ncol + c * FH + i];
    }
  }
}

/* adjoint of nk = ncol * k columns of seeds (column j belongs to window j % ncol): (ax', ah') -> (ax, ah), reading
   the forward's intermediates fw (none NULL: the rollout's adjoint passes its buffers) */
static void fused_adjoint(const double* fw, casadi_int ncol, casadi_int nk, const double* sx, const double* sh,
                          double* ax, double* ah, double* ws) {
  casadi_int l, j, i;
  double *AH = ws, *AB = AH + FH * nk, *AGI = AB + FH * nk, *AGH = AGI + 3 * FH * nk, *AHP = AGH + 3 * FH * nk;
  double *AY = AHP + FH * nk, *AX = AY + FD * nk;
  for (j = 0; j < nk; ++j)
    for (i = 0; i < FD; ++i) {
      double s = sx[j * FD + i];
      AY[j * FD + i] = FC_out[i] * s;
#if FVEL
      AX[j * FD + i] = s + FALPHA[i] * s + sh[j * FC + FL * FH + i];
      ah[j * FC + FL * FH + i] = -FALPHA[i] * s;
#else
      AX[j * FD + i] = s;
#endif
    }
  for (j = 0; j < nk; ++j) for (i = 0; i < FH; ++i) AH[j * FH + i] = sh[j * FC + (FL - 1) * FH + i];
  fprod(FF_outT, FH, FD, AY, FD, nk, AH, FH, 1);
  for (l = FL - 1; l >= 0; --l) {
    const double *G = fw + l * 8 * FH * ncol, *GH = G + 3 * FH * ncol, *HP = GH + 3 * FH * ncol;
    for (j = 0; j < nk; ++j) {
      casadi_int c = j % ncol;
      const double *g = G + c * 3 * FH, *gh = GH + c * 3 * FH, *hp = HP + c * FH;
      const double* a = AH + j * FH;
      double *agi = AGI + j * 3 * FH, *agh = AGH + j * 3 * FH, *ahp = AHP + j * FH;
      for (i = 0; i < FH; ++i) {
        double r = g[i], z = g[FH + i], n = g[2 * FH + i];
        double an = a[i] * (1 - z), az = a[i] * (hp[i] - n);
        double aan = an * (1 - n * n), aaz = az * z * (1 - z), aar = aan * gh[2 * FH + i] * r * (1 - r);
        ahp[i] = a[i] * z;
        agi[i] = aar; agi[FH + i] = aaz; agi[2 * FH + i] = aan;
        agh[i] = aar; agh[FH + i] = aaz; agh[2 * FH + i] = aan * r;
      }
    }
    fprod(FF_hhT[l], FH, 3 * FH, AGH, 3 * FH, nk, AHP, FH, 1);
    for (j = 0; j < nk; ++j) for (i = 0; i < FH; ++i) ah[j * FC + l * FH + i] = AHP[j * FH + i];
    if (l > 0) {  /* the layer's input is the hidden state below: its adjoint joins that layer's seed */
      for (j = 0; j < nk; ++j) for (i = 0; i < FH; ++i) AB[j * FH + i] = sh[j * FC + (l - 1) * FH + i];
      fprod(FF_ihT[l], FH, 3 * FH, AGI, 3 * FH, nk, AB, FH, 1);
      { double* t = AH; AH = AB; AB = t; }
    } else {
      fprod(FF_ihT[0], FD, 3 * FH, AGI, 3 * FH, nk, AX, FD, 1);
    }
  }
  for (j = 0; j < nk * FD; ++j) ax[j] = AX[j];
}
#define FUSED_WORK(NK) ((NK) * (10 * FH + 2 * FD))

/* the rollout of nt steps (one window): x_t = x_next(x_{t-1}, h_{t-1}) + dl[:, t] from (x0, h0), S[:, t] = x_t and
   aux[:, t] the step's intermediates; one call for the whole horizon, so CasADi's virtual machine runs one node
   instead of a few per step (NULL: zeros in, not wanted out) */
#define ROLL_WORK(NT) (FD * (NT) + FUSED_AUX(1) * (NT) + 2 * FC)
static void fused_rollout(const double* h0, const double* x0, const double* dl, casadi_int nt, double* S,
                          double* aux, double* ws) {
  double *Sw = S ? S : ws, *A = aux ? aux : ws + FD * nt, *hb = ws + FD * nt + FUSED_AUX(1) * nt;
  double* ha = hb + FC;
  casadi_int t, i;
  for (i = 0; i < FC; ++i) hb[i] = h0 ? h0[i] : 0;
  for (t = 0; t < nt; ++t) {
    const double* x = t ? Sw + (t - 1) * FD : x0;
    double* xn = Sw + t * FD;
    double z[FD];
    if (!x) { for (i = 0; i < FD; ++i) z[i] = 0; x = z; }
    fused_forward(x, hb, 1, xn, ha, A + t * FUSED_AUX(1));  /* its intermediates are its work: no copy */
    if (dl) for (i = 0; i < FD; ++i) xn[i] += dl[t * FD + i];
    { double* sw = hb; hb = ha; ha = sw; }
  }
}
/* its adjoint for nk directions of seeds on S (sS: direction j, step t at (j nt + t) FD, CasADi's layout of nk
   horizontally stacked seeds): the adjoints of h0 (C x nk), x0 (D x nk) and dl (D x nt nk), reading the forward's
   aux (recomputed when NULL) */
#define ROLL_ADJ_WORK(NT, NK) (ROLL_WORK(NT) + 2 * (FD + FC) * (NK) + FUSED_WORK(NK))
static void fused_rollout_adjoint(const double* h0, const double* x0, const double* dl, const double* aux,
                                  casadi_int nt, casadi_int nk, const double* sS, double* ah0, double* ax0,
                                  double* adl, double* ws) {
  double *sx, *sh, *ax, *ah, *wk;
  casadi_int t, j, i;
  if (!aux) { fused_rollout(h0, x0, dl, nt, 0, ws + FD * nt, ws); aux = ws + FD * nt; }
  sx = ws + ROLL_WORK(nt); sh = sx + FD * nk; ax = sh + FC * nk; ah = ax + FD * nk; wk = ah + FC * nk;
  for (t = nt - 1; t >= 0; --t) {
    /* the adjoint of x_t: the seed on S[:, t] plus what step t + 1 sent back; of h_t: what step t + 1 sent back */
    for (j = 0; j < nk; ++j)
      for (i = 0; i < FD; ++i) {
        double a = (t < nt - 1 ? ax[j * FD + i] : 0) + (sS ? sS[(j * nt + t) * FD + i] : 0);
        sx[j * FD + i] = a;
        if (adl) adl[(j * nt + t) * FD + i] = a;  /* x_t = x_next + dl_t */
      }
    for (j = 0; j < nk * FC; ++j) sh[j] = t < nt - 1 ? ah[j] : 0;
    fused_adjoint(aux + t * FUSED_AUX(1), 1, nk, sx, sh, ax, ah, wk);
  }
  if (ax0) for (j = 0; j < nk * FD; ++j) ax0[j] = ax[j];
  if (ah0) for (j = 0; j < nk * FC; ++j) ah0[j] = ah[j];
}
#define FUSED_IO(NAME, NI, NO, SPI, SPO, WORK) \
EXPORT casadi_int NAME##_n_in(void) { return NI; } \
EXPORT casadi_int NAME##_n_out(void) { return NO; } \
EXPORT const casadi_int* NAME##_sparsity_in(casadi_int i) { return SPI(i); } \
EXPORT const casadi_int* NAME##_sparsity_out(casadi_int i) { return SPO(i); } \
EXPORT int NAME##_work(casadi_int* a, casadi_int* r, casadi_int* iw, casadi_int* w) { \
  if (a) *a = NI; if (r) *r = NO; if (iw) *iw = 0; if (w) *w = WORK; return 0; }
"""

def _mk_cols_c(name: str, scalar: str, vec: str, lanes: int) -> str:
    """C of ``name``: Y (+)= W X for cw <= 4 columns (a compile-time constant once inlined) with W and X of type
    ``scalar`` and Y double; each block of rows keeps its cw columns of Y in registers over all of n. One column:
    blocks of 4 ``vec`` (``lanes`` each) while they last, with two interleaved sums over j (8 independent chains
    of fused multiply-adds, not 2: a chain waits for its last add). Several columns: blocks of 2 ``vec``, each
    weight load shared by the columns (blocks of 4, or two sums, were slower there; docs/experiments.md). The
    rest in blocks of 2. W's columns are
    ``ldw`` apart, a multiple of 2 ``lanes`` >= m (the fused step's padded weight copies, zero rows below m):
    every row is in a full block, and only the first m rows of Y are written. The float64 and the float32
    product of the fused step are this one kernel."""
    def block(nb: int) -> str:
        """One block of nb vectors of rows: accumulators a{k}[c] (row vector k, column c), written out per k (arrays
        indexed by the column alone, as gcc keeps them in registers; a 2-D array of vectors went to memory)."""
        ks = range(nb)
        acc = " ".join(f"@VEC@ a{k}[4] = {{{{0}}}}, b{k} = {{0}}, w{k};" for k in ks)

        def load(col: str) -> str:
            return " ".join(f"__builtin_memcpy(&w{k}, W + ({col}) * ldw + i0 + {k} * @L@, sizeof w{k});" for k in ks)

        one = " ".join(f"a{k}[0] += w{k} * x0;" for k in ks)
        two = " ".join(f"b{k} += w{k} * x1;" for k in ks)
        many = " ".join(f"a{k}[c] += w{k} * x;" for k in ks)
        store = "\n".join(
            f"      for (q = 0; q < @L@ && i0 + {k} * @L@ + q < m; ++q) y[{k} * @L@ + q] = acc ? y[{k} * @L@ + q] + "
            f"a{k}[c][q] : a{k}[c][q];" for k in ks)
        return f"""  for (; {"cw == 1 && " if nb == 4 else ""}i0 + {nb} * @L@ <= ldw; i0 += {nb} * @L@) {{
    {acc}
    if (cw == 1) {{  /* two interleaved sums over j */
      for (j = 0; j + 2 <= n; j += 2) {{
        const @S@ x0 = xs[0][j], x1 = xs[0][j + 1];
        {load("j")} {one}
        {load("j + 1")} {two}
      }}
      for (; j < n; ++j) {{ const @S@ x0 = xs[0][j]; {load("j")} {one} }}
      {" ".join(f"a{k}[0] += b{k};" for k in ks)}
    }} else {{
      for (j = 0; j < n; ++j) {{
        {load("j")}
        for (c = 0; c < cw; ++c) {{ const @S@ x = xs[c][j]; {many} }}
      }}
    }}
    for (c = 0; c < cw; ++c) {{  /* the padding's rows are not written */
      double* y = Y + c * ldy + i0;
{store}
    }}
  }}
"""

    src = f"""/* @NAME@: see export._mk_cols_c */
static inline __attribute__((always_inline)) void @NAME@(const @S@* W, casadi_int m, casadi_int ldw,
    casadi_int n, const @S@* const* xs, const int cw, double* Y, casadi_int ldy, int acc) {{
  casadi_int i0 = 0, j, q;
  int c;
{block(4)}{block(2)}}}
"""
    return src.replace("@NAME@", name).replace("@S@", scalar).replace("@VEC@", vec).replace("@L@", str(lanes))


_FUSED_C = (_FUSED_C
            .replace("@MK_COLS@\n", _mk_cols_c("mk_cols", "double", "v8", 8))
            .replace("@MKF_COLS@\n", _mk_cols_c("mkf_cols", "float", "f16", 16)))


def _c_vector(name: str, values: np.ndarray) -> str:
    return f"static const double {name}[{len(values)}] = {{{','.join(float(v).hex() for v in values)}}};"


class _FusedStep:
    """The decoder's rollout of a horizon as one compiled C function, with its exact adjoint for 1..8 directions.

    :class:`_LinearMaps` makes each product fast, but the rest of a step (gates, slices and their
    adjoints) stays ~30 CasADi nodes per step and direction; here a step and its reverse sweep are one C
    function each (``fused_forward``, ``fused_adjoint``), and :meth:`rollout` runs them over the whole
    horizon in one call each way (``fused_rollout``, ``fused_rollout_adjoint``). Each step keeps its
    gates (the rollout's second output ``aux``), which the adjoint reads instead of recomputing them (``aux``
    is internal: it has no derivatives, a seed on it is ignored). Every product (any number of columns: one
    forward, several seeds) is one register-blocked kernel (``fprod``) on copies of the weights made when
    the library loads, their columns zero-padded to whole row blocks and aligned. First order only: reverse
    derivatives for 1..8 directions and no forward or higher ones; see :meth:`CasadiGRU.first_order_rollout`.
    One library per horizon, compiled on first use (:class:`~trajopt_nlp.native.CBuild`, cached on disk).

    ``precision="single"``: the weight products (forward and adjoint) in float32, the copies of the weights
    float and each product's input rounded to float; states, gates and seeds stay float64. Twice the SIMD
    lanes and half the bytes of weights read per product, for values and derivatives that are those of the
    float64 step to about 1e-6 relative, no longer to rounding (see :data:`OBJECTIVE_ROUNDING`).
    """

    def __init__(self, weights: GRUWeights, maps: _LinearMaps, tag: str, precision: str = "double") -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.weights, self.precision = weights, precision
        self.tag = tag if precision == "double" else f"{tag}_f32"
        # the forward's intermediates: per layer [r; z; n], W_hh h + b_hh, h, h' (8 H), and W_out h'
        self.aux_size = 8 * weights.hidden_size * weights.num_layers + weights.state_dim
        self._maps = maps
        self._rollouts: dict[int, ca.Function] = {}

    def _common(self, maps: _LinearMaps, binary: bool) -> tuple[list[str], dict[str, bytes]]:
        """The C of every horizon's library: the weights (arrays only: the products' own Functions are the linear
        maps' library), biases and sizes, and the fused kernels."""
        w = self.weights
        D, H, L, C = w.state_dim, w.hidden_size, w.num_layers, w.carry_size
        src, blobs = maps._c_source(w.matrices(), binary=binary, wrappers=False)
        parts = [src, "#include <math.h>", f"#define FD {D}", f"#define FH {H}", f"#define FL {L}", f"#define FC {C}",
                 f"#define FVEL {int(w.velocity)}", f"#define FSINGLE {int(self.precision == 'single')}",
                 "static const double* const FW_ih[FL] = {" + ",".join(f"W_ih{i}" for i in range(L)) + "};",
                 "static const double* const FW_ihT[FL] = {" + ",".join(f"W_ih{i}T" for i in range(L)) + "};",
                 "static const double* const FW_hh[FL] = {" + ",".join(f"W_hh{i}" for i in range(L)) + "};",
                 "static const double* const FW_hhT[FL] = {" + ",".join(f"W_hh{i}T" for i in range(L)) + "};",
                 "#define FW_out W_out", "#define FW_outT W_outT",
                 f"static const double FB_ih[FL][{3 * H}] = {{"
                 + ",".join("{" + ",".join(float(v).hex() for v in b) + "}" for b in w.b_ih) + "};",
                 f"static const double FB_hh[FL][{3 * H}] = {{"
                 + ",".join("{" + ",".join(float(v).hex() for v in b) + "}" for b in w.b_hh) + "};",
                 _c_vector("FB_out", w.b_out), _c_vector("FC_out", w.out_scale),
                 _c_vector("FALPHA", w.damping if w.velocity else np.zeros(D)), _FUSED_C]
        return parts, blobs

    def _rollout_source(self, steps: int, binary: bool) -> tuple[str, dict[str, bytes]]:
        """The C of :meth:`rollout`: ``fused_rollout`` for ``steps`` steps and its adjoint for 1..8 directions."""
        w = self.weights
        D, C, A, T = w.state_dim, w.carry_size, self.aux_size, int(steps)
        parts, blobs = self._common(self._maps, binary)
        name = self.name(T)
        parts += [f"static const casadi_int rp_h[3] = {{{C}, 1, 1}}, rp_x[3] = {{{D}, 1, 1}}, "
                  f"rp_dl[3] = {{{D}, {T}, 1}}, rp_aux[3] = {{{A}, {T}, 1}};",
                  "static const casadi_int* rspi(casadi_int i) { return i == 0 ? rp_h : i == 1 ? rp_x : "
                  "i == 2 ? rp_dl : 0; }",
                  "static const casadi_int* rspo(casadi_int i) { return i == 0 ? rp_dl : i == 1 ? rp_aux : 0; }",
                  f"EXPORT int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{ "
                  f"fused_rollout(arg[0], arg[1], arg[2], {T}, res[0], res[1], w); return 0; }}",
                  f"FUSED_IO({name}, 3, 2, rspi, rspo, ROLL_WORK({T}))"]
        # CasADi's reverse derivative, adj{k}_NAME: (h0, x0_n, delta_n, out_S_n, out_aux, adj_S_n, adj_aux) -> (adj_h0,
        # adj_x0_n, adj_delta_n); the nominal states and the seeds on aux are declared structurally zero (never read,
        # never formed), the rest dense
        def zeros(rows: int, cols: int) -> str:  # CasADi's compressed-column sparsity of an all-zero matrix
            return "{" + ", ".join(map(str, [rows, cols, *[0] * (cols + 1)])) + "}"

        parts.append(f"static const casadi_int rp_z[{T + 3}] = {zeros(D, T)};")
        for k in range(1, CACHED_DIRECTIONS + 1):
            parts += [f"static const casadi_int rp_s{k}[3] = {{{D}, {T * k}, 1}}, rp_h{k}[3] = {{{C}, {k}, 1}}, "
                      f"rp_x{k}[3] = {{{D}, {k}, 1}}, rp_za{k}[{T * k + 3}] = {zeros(A, T * k)};",
                      f"static const casadi_int* rspa{k}(casadi_int i) {{ return i == 0 ? rp_h : i == 1 ? rp_x : "
                      f"i == 2 ? rp_dl : i == 3 ? rp_z : i == 4 ? rp_aux : i == 5 ? rp_s{k} : "
                      f"i == 6 ? rp_za{k} : 0; }}",
                      f"static const casadi_int* rspao{k}(casadi_int i) {{ return i == 0 ? rp_h{k} : "
                      f"i == 1 ? rp_x{k} : i == 2 ? rp_s{k} : 0; }}",
                      f"EXPORT int adj{k}_{name}(const double** arg, double** res, casadi_int* iw, double* w, "
                      f"int mem) {{ fused_rollout_adjoint(arg[0], arg[1], arg[2], arg[4], {T}, {k}, arg[5], res[0], "
                      "res[1], res[2], w); return 0; }",
                      f"FUSED_IO(adj{k}_{name}, 7, 3, rspa{k}, rspao{k}, ROLL_ADJ_WORK({T}, {k}))"]
        return "\n".join(parts) + "\n", blobs

    def rollout(self, steps: int) -> ca.Function:
        """``(h0, x0_n, delta_n [D x steps]) -> (S_n [D x steps], aux)``: the whole rollout as one C call, and its
        reverse sweep for 1..8 directions as one more. An MX graph of one call per step ran a few virtual-machine
        nodes per step each way (the call, the column of δ, the sum, the seeds' slices); here the horizon is one
        node (docs/experiments.md, "One C call per horizon"). Built on first use (a RuntimeError where the compiler
        fails)."""
        steps = int(steps)
        if steps not in self._rollouts:
            lib = str(_build_with_weights(lambda binary: self._rollout_source(steps, binary)))
            base = self.name(steps)
            # the externals themselves, no MX Function around them: one of those copies each input into its own work
            # and each output out of it (the intermediates twice per iterate)
            cache = {f"adj{k}_{base}": ca.external(f"adj{k}_{base}", lib) for k in range(1, CACHED_DIRECTIONS + 1)}
            self._rollouts[steps] = ca.external(base, lib, {"cache": cache, "max_num_dir": CACHED_DIRECTIONS,
                                                            "enable_forward": False, "enable_fd": False})
        return self._rollouts[steps]

    def name(self, steps: int) -> str:
        """The C name of the rollout of ``steps`` steps (its adjoints: ``adj{k}_`` + it)."""
        return f"{self.tag}_fused_rollout{steps}"


# -- the exported decoder ------------------------------------------------------------------------
class CasadiGRU:
    """The decoder as CasADi Functions (``step``, ``rollout(T)``) plus (de)normalisation."""

    def __init__(self, weights: GRUWeights, variant: str = DEFAULT_VARIANT) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self.weights = weights
        self.mean = weights.mean.copy()
        self.std = weights.std.copy()
        self._tag = f"gru{weights.digest()}"
        self._maps: _LinearMaps | None = None
        if variant in ("blas", "kernel"):
            try:
                self._maps = _LinearMaps(weights.matrices(), variant, self._tag)
            except RuntimeError as err:
                if variant != "kernel":
                    raise
                warnings.warn(f"'kernel' variant unavailable ({err}); using 'blas'", RuntimeWarning,
                              stacklevel=2)
                variant = "blas"
                self._maps = _LinearMaps(weights.matrices(), variant, self._tag)
        self.variant = variant
        self.step = self._make_step()
        self._rollouts: dict[tuple, ca.Function] = {}
        self._fused: dict[str, _FusedStep] = {}
        self._fused_failed: set[str] = set()  # the precisions whose fused rollout did not build

    # sizes
    @property
    def state_dim(self) -> int:
        return self.weights.state_dim

    @property
    def hidden_size(self) -> int:
        return self.weights.hidden_size

    @property
    def num_layers(self) -> int:
        return self.weights.num_layers

    def _matvec(self) -> Callable[[str, ca.MX], ca.MX]:
        if self._maps is not None:
            return self._maps
        dms = {k: ca.DM(w) for k, w in self.weights.matrices().items()}
        return lambda key, v: ca.mtimes(dms[key], v)

    def _make_step(self) -> ca.Function:
        D, LH = self.state_dim, self.weights.carry_size
        x, h = ca.MX.sym("x_n", D), ca.MX.sym("h", LH)
        xn, hn = _gru_step_expr(self.weights, x, h, self._matvec())
        return ca.Function("gru_step", [x, h], [xn, hn], ["x_n", "h"], ["x_next_n", "h_next"])

    def rollout(self, steps: int, unroll: str | None = None) -> ca.Function:
        """``(h0 [L*H], x0_n [D], delta_n [D x T]) -> S_n [D x T]``, with ``x̃_k = x_next + δ_k`` fed back.

        ``unroll``: ``"mapaccum"`` (T calls of the step Function; default for "mx") or ``"inline"``
        (the step's expression repeated; default for "blas"/"kernel", whose per-step graph is ~30 nodes).
        """
        if steps < 1:
            raise ValueError("steps must be >= 1")
        unroll = unroll or ("inline" if self._maps is not None else "mapaccum")
        if unroll not in ("inline", "mapaccum"):
            raise ValueError(f"unroll must be 'inline' or 'mapaccum', got {unroll!r}")
        if (steps, unroll) in self._rollouts:
            return self._rollouts[(steps, unroll)]
        D, LH = self.state_dim, self.weights.carry_size
        h0, x0, dl = ca.MX.sym("h0", LH), ca.MX.sym("x0_n", D), ca.MX.sym("delta_n", D, steps)
        if unroll == "inline":  # the reverse sweep reuses the forward values (mapaccum re-runs them)
            matvec = self._maps if self._maps is not None else self._matvec()
            x, h, cols = x0, h0, []
            for k in range(steps):
                xn, h = _gru_step_expr(self.weights, x, h, matvec)
                x = xn + dl[:, k]
                cols.append(x)
            S = ca.horzcat(*cols)
        else:
            xs, hs, ds = ca.MX.sym("x", D), ca.MX.sym("h", LH), ca.MX.sym("d", D)
            xn, hn = self.step(xs, hs)
            F = ca.Function("gru_step_delta", [xs, hs, ds], [xn + ds, hn])
            S, _ = F.mapaccum("gru_acc", steps, [0, 1], [0, 1])(x0, h0, dl)
        f = ca.Function(f"gru_rollout{steps}", [h0, x0, dl], [S], ["h0", "x0_n", "delta_n"], ["S_n"])
        self._rollouts[(steps, unroll)] = f
        return f

    def _fused_step(self, precision: str = "double") -> _FusedStep | None:
        """The fused step of this precision (its libraries compile per horizon on first use), or None without the
        compiled kernel or after its build failed."""
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if self.variant != "kernel" or self._maps is None or precision in self._fused_failed:
            return None
        if precision not in self._fused:  # (nothing compiles here: each horizon's library on first use)
            self._fused[precision] = _FusedStep(self.weights, self._maps, self._tag, precision)
        return self._fused[precision]

    @property
    def fused(self) -> bool:
        """Whether :meth:`first_order_rollout` has the fused C step (the "kernel" variant with a compiler)."""
        return self.has_fused("double")

    def has_fused(self, precision: str) -> bool:
        """Whether :meth:`first_order_rollout` of this precision is the fused C step (else the float64 rollout)."""
        return self._fused_step(precision) is not None

    def first_order_rollout(self, steps: int, precision: str = "double") -> ca.Function:
        """:meth:`rollout` with the fused C step (:class:`_FusedStep`): the same values and exact reverse
        derivatives (up to 8 directions at once), nothing else. For the Functions a first-order solver calls
        per iterate (values, Jacobians, gradients); second derivatives need :meth:`rollout`. The same as
        :meth:`rollout` for the "mx" and "blas" variants (no compiled kernel), in either precision.
        ``precision="single"``: the step's weight products in float32 (see :class:`_FusedStep`).
        """
        if steps < 1:
            raise ValueError("steps must be >= 1")
        fused = self._fused_step(precision)
        if fused is None:
            return self.rollout(steps)
        key = (steps, "fused", precision)
        if key not in self._rollouts:
            D, LH = self.state_dim, self.weights.carry_size
            h0, x0, dl = ca.MX.sym("h0", LH), ca.MX.sym("x0_n", D), ca.MX.sym("delta_n", D, steps)
            try:
                whole = fused.rollout(steps)
            except RuntimeError as err:  # the linear maps compiled, so this is unlikely
                warnings.warn(f"fused {precision}-precision step unavailable ({err}); using the float64 rollout",
                              RuntimeWarning, stacklevel=2)
                self._fused_failed.add(precision)  # has_fused says so from now on
                return self.rollout(steps)
            S, _ = whole(h0, x0, dl)
            name = f"gru_rollout{steps}_fused" + ("_f32" if precision == "single" else "")
            self._rollouts[key] = ca.Function(name, [h0, x0, dl], [S], ["h0", "x0_n", "delta_n"], ["S_n"])
        return self._rollouts[key]

    # normalisation: s = (s_n + offset) * std + mean, column-wise for [D x T]
    def normalize(self, s: Num, offset_n: np.ndarray | None = None) -> Num:
        """Raw states -> network coordinates ``(s - mean) / std - offset_n``."""
        off = np.zeros(self.state_dim) if offset_n is None else np.ravel(offset_n)
        return _affine(s, 1.0 / self.std, -self.mean / self.std - off)

    def denormalize(self, s_n: Num, offset_n: np.ndarray | None = None) -> Num:
        """Network coordinates -> raw states ``(s_n + offset_n) * std + mean`` (numpy or CasADi)."""
        off = np.zeros(self.state_dim) if offset_n is None else np.ravel(offset_n)
        return _affine(s_n, self.std, self.mean + off * self.std)


def _affine(v: Num, scale: np.ndarray, shift: np.ndarray) -> Num:
    """``v * scale + shift`` per row (DOF) of a [D] or [D x T] array, numpy or CasADi."""
    if isinstance(v, np.ndarray):
        return v * (scale if v.ndim == 1 else scale[:, None]) + (shift if v.ndim == 1 else shift[:, None])
    T = v.shape[1]
    return v * ca.repmat(ca.DM(scale), 1, T) + ca.repmat(ca.DM(shift), 1, T)


def export_decoder(model: MotionGRU, variant: str = DEFAULT_VARIANT) -> CasadiGRU:
    """Export ``model``'s decoder (float64 constants) as a :class:`CasadiGRU` of the given variant."""
    return CasadiGRU(GRUWeights.from_model(model), variant)


class DecoderStart(NamedTuple):
    """The parameters of ``rollout`` for one observed window, and its coordinate offset."""

    h0: np.ndarray  # [L*H], encoder's final hidden state, layer-major
    x0_n: np.ndarray  # [D], decoder start in network coordinates
    offset_n: np.ndarray  # [D], normalised state = network state + offset_n


@torch.no_grad()
def initial_state(model: MotionGRU, observed: np.ndarray) -> DecoderStart:
    """``(h0, x0_n, offset_n)`` from raw observed states ``[t, D]``, computed with float64 torch.

    Uses :meth:`MotionGRU.prepare` (``encode`` of the observed window in network coordinates);
    models without it: ``h0 = encode(normalize(obs))``, ``x0_n`` = last normalised state, offset 0.
    """
    obs = np.asarray(observed, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != model.cfg.state_dim:
        raise ValueError(f"observed must be [t, {model.cfg.state_dim}], got {obs.shape}")
    m = copy.deepcopy(model).to(torch.float64).eval()
    obs_t = torch.from_numpy(obs)[None]
    h, x0, off, x_prev = m.prepare(obs_t)
    return DecoderStart(decoder_carry(m, h, x_prev)[0].numpy().copy(), x0[0].numpy().copy(),
                        off[0].numpy().copy())


def decoder_carry(model: MotionGRU, h: torch.Tensor, x_prev: torch.Tensor) -> torch.Tensor:
    """The step's recurrent vector [B, carry] from encoder states [L, B, H] (and x_prev [B, D])."""
    flat = h.permute(1, 0, 2).reshape(h.shape[1], -1)
    if getattr(model.cfg, "residual", "position") != "position":
        flat = torch.cat([flat, x_prev], dim=1)
    return flat


def split_carry(model: MotionGRU, carry: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The inverse of :func:`decoder_carry`: encoder states [L, B, H] and x_prev [B, D] (``None`` for a
    position residual) from the recurrent vectors [B, carry]."""
    n_l, n_h = model.cfg.num_layers, model.cfg.hidden_size
    h = carry[:, :n_l * n_h].reshape(carry.shape[0], n_l, n_h).permute(1, 0, 2).contiguous()
    x_prev = carry[:, n_l * n_h:] if getattr(model.cfg, "residual", "position") != "position" else None
    return h, x_prev

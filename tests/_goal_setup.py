"""Small random-weight GRUs on the real HDM05 skeleton, for the NLP and predictor tests.

Import as ``from _goal_setup import ...`` (pytest puts ``tests/`` on ``sys.path``). Everything that
reads the shared data goes through :func:`_data.require_data` (skip locally, fail under CI).

The models are untrained (random weights) but realistic in every other way: 62-DOF HDM05 states,
24 Hz, a canonical base frame, and normalisation / output scale computed from the canonical
windows of a real clip, exactly as ``trajopt_nlp/training.py`` does. Also here: the goal-cost oracle
written in plain torch (``model.decode`` + :class:`TorchSkeletonFK`), independent of the CasADi
export and of the Pinocchio-derived symbolic kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import torch
from _data import require_data
from scipy.spatial.transform import Rotation

from trajopt_nlp.canonical import BaseFrame, canonicalize_windows
from trajopt_nlp.data import load_motion
from trajopt_nlp.data.asf_amc import read_asf
from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.export import CasadiGRU, export_decoder, initial_state
from trajopt_nlp.kinematics import FRAME_SCHEMES, KinematicModel, SymbolicKinematics, skeleton_fk
from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK
from trajopt_nlp.metric import DeltaMetric
from trajopt_nlp.model import GRUConfig, MotionGRU
from trajopt_nlp.nlp import GoalNLP, ProblemSpec

FPS = 24.0
N_OBS = 8  # observed frames (1/3 s)
ASF = "hdm05/mm/HDM_mm.asf"
CLIP = "hdm05/mm/HDM_mm_grabHighR_017_120.amc"
#: clips whose canonical windows set the normalisation (a mix of motions, like a training set's spread)
NORM_CLIPS = (CLIP, "hdm05/mm/HDM_mm_depositFloorR_019_120.amc",
              "hdm05/mm/HDM_mm_jogLeftCircle4StepsRstart_011_120.amc", "hdm05/mm/HDM_mm_kickLFront1Reps_019_120.amc",
              "hdm05/mm/HDM_mm_squat1Reps_037_120.amc", "hdm05/mm/HDM_mm_throwBasketball_010_120.amc")
START = 20  # first observed frame of the test window in the 24 Hz clip
SHIFT = np.array([0.10, -0.06, 0.12])  # goal = the GRU's own hand end + this (m, canonical frame): ~17 cm


@cache
def skeleton() -> Skeleton:
    return read_asf(require_data(ASF)).skeleton


@cache
def clip_states() -> np.ndarray:
    """The test clip at 24 Hz, world frame, [N, 62]."""
    m = load_motion(require_data(CLIP)).resample(FPS)
    assert m.skeleton.layout().dim == 62
    return m.states


def window(start: int = START, n: int = N_OBS) -> np.ndarray:
    """``n`` consecutive observed states (world frame) of the clip."""
    return clip_states()[start:start + n].copy()


@cache
def normalisation(horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, std and per-DOF output scale of canonical windows of :data:`NORM_CLIPS` (as trajopt_nlp/training.py)."""
    length = N_OBS + horizon
    windows = []
    for rel in NORM_CLIPS:
        s = load_motion(require_data(rel)).resample(FPS).states
        windows += [s[i:i + length] for i in range(len(s) - length + 1)]
    canon = canonicalize_windows(np.stack(windows), N_OBS - 1, "yaw_translation")
    flat = canon.reshape(-1, canon.shape[-1])
    mean, std = flat.mean(axis=0), np.maximum(flat.std(axis=0), 1e-2)
    d = np.diff(canon, axis=1).reshape(-1, canon.shape[-1]) / std
    return mean, std, np.maximum(np.sqrt((d ** 2).mean(axis=0)), 1e-3)


@cache
def make_model(residual: str = "position", hidden: int = 16, horizon: int = 6, seed: int = 0) -> MotionGRU:
    """A random-weight float64 GRU on the HDM05 skeleton (do not modify the cached instance)."""
    mean, std, scale = normalisation(horizon)
    torch.manual_seed(seed)
    cfg = GRUConfig(62, hidden, 1, fps=FPS, observed_frames=N_OBS, predicted_frames=horizon, residual=residual)
    m = MotionGRU(cfg, mean, std, skeleton().layout().angular_mask(), scale)
    with torch.no_grad():  # a drifting, not a standing-still, prediction
        m.out.bias.normal_(0.0, 0.2)
        if residual == "damped":  # a different α per DOF
            m.damping_logit.normal_(1.0, 1.0)
    return m.double().eval()


@cache
def exported(model: MotionGRU, variant: str = "mx") -> CasadiGRU:
    return export_decoder(model, variant)


@cache
def kinematics() -> tuple[KinematicModel, SymbolicKinematics]:
    km = KinematicModel.from_skeleton(skeleton())
    return km, SymbolicKinematics(km)


@dataclass
class Problem:
    """One goal NLP with its parameter vector and the inputs the torch oracle needs."""

    nlp: GoalNLP
    p: np.ndarray
    canon: np.ndarray  # observed window in its canonical frame [N_OBS, 62]
    goal: np.ndarray  # canonical frame (3,)
    lam: float
    frame: str
    model: MotionGRU


def gru_end(model: MotionGRU, canon: np.ndarray, horizon: int, frame: str) -> np.ndarray:
    """Where the unconditioned GRU puts ``frame`` at the last step (numpy skeleton FK, canonical frame)."""
    with torch.no_grad():
        s = model(torch.as_tensor(canon)[None], horizon)[0].numpy()
    return frame_position(s[-1:], frame)[0]


def make_problem(model: MotionGRU, horizon: int, formulation: str = "single", constraint: str = "penalty",
                 frame: str = "right_wrist", lam: float = 1000.0, shift: np.ndarray = SHIFT,
                 variant: str = "mx", start: int = START, metric: DeltaMetric | None = None,
                 first_order: bool = False) -> Problem:
    canon = BaseFrame.of_state(window(start)[-1], "yaw_translation").to_canonical(window(start))
    dec = exported(model, variant)
    metric = metric or DeltaMetric.identity(model.cfg.state_dim)
    nlp = GoalNLP(dec.step, kinematics()[1], model.mean.numpy(), model.std.numpy(),
                  ProblemSpec(horizon, frame, formulation, constraint, metric.name, metric.ramp),
                  rollout=dec.rollout(horizon) if formulation == "single" else None, metric=metric,
                  first_order_rollout=dec.first_order_rollout(horizon) if first_order else None)
    goal = gru_end(model, canon, horizon, frame) + np.asarray(shift, dtype=float)
    st = initial_state(model, canon)
    return Problem(nlp, nlp.parameters(st.h0, st.x0_n, goal, lam, st.offset_n), canon, goal, lam, frame, model)


# -- independent oracles ---------------------------------------------------------------------
def frame_position(states: np.ndarray, frame: str) -> np.ndarray:
    """World positions [N, 3] of a semantic frame by the numpy skeleton FK (no Pinocchio, no CasADi)."""
    kind, name = FRAME_SCHEMES["asf"][frame]
    states = np.atleast_2d(states)
    if kind == "joint":
        return states[:, 0:3].copy()
    joints, tips = skeleton_fk(skeleton(), states)
    return joints[name] if kind == "bone" else tips[name]


def torch_residual(model: MotionGRU, canon: np.ndarray, goal: np.ndarray, frame: str,
                   delta: torch.Tensor) -> torch.Tensor:
    """φ(s̃_T(δ)) − p* in plain torch; δ is [T, D] (row k = δ_k, i.e. CasADi's vec order)."""
    h, x0, offset, x_prev = model.prepare(torch.as_tensor(canon, dtype=torch.float64)[None])
    s_n = model.decode(h, x0, delta.shape[0], delta[None], x_prev) + offset[:, None]
    s_t = model.denormalize(s_n[0, -1])
    return TorchSkeletonFK(skeleton()).position(s_t, frame) - torch.as_tensor(goal, dtype=torch.float64)


def torch_cost(model: MotionGRU, canon: np.ndarray, goal: np.ndarray, lam: float, frame: str,
               delta: torch.Tensor, factors: np.ndarray | None = None) -> torch.Tensor:
    """V = ‖z‖² + λ‖φ(s̃_T(δ)) − p*‖² in plain torch, δ_k = F_k z_k (``factors`` [T, D, D]; default I)."""
    z = delta
    if factors is not None:
        delta = torch.einsum("kij,kj->ki", torch.as_tensor(factors, dtype=torch.float64), z)
    r = torch_residual(model, canon, goal, frame, delta)
    return (z ** 2).sum() + lam * (r ** 2).sum()


def torch_rollout(model: MotionGRU, canon: np.ndarray, delta: np.ndarray | None, steps: int) -> np.ndarray:
    """Raw states [steps, D] of the torch decoder with additive δ [steps, D] (normalised units)."""
    with torch.no_grad():
        h, x0, offset, x_prev = model.prepare(torch.as_tensor(canon, dtype=torch.float64)[None])
        d = None if delta is None else torch.as_tensor(np.asarray(delta, dtype=float))[None]
        return model.denormalize(model.decode(h, x0, steps, d, x_prev) + offset[:, None])[0].numpy()


def rigid(states: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    """Rotate whole-body states about the world z axis by ``yaw`` and shift them (written out, no canonical.py)."""
    out = np.array(states, dtype=float, copy=True)
    rz = Rotation.from_euler("z", yaw)
    out[:, 0:3] = rz.apply(out[:, 0:3]) + shift
    out[:, 3:6] = (rz * Rotation.from_rotvec(out[:, 3:6])).as_rotvec()
    return out


def rigid_point(p: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("z", yaw).apply(np.asarray(p, dtype=float)) + shift


def base_frame_of(state: np.ndarray) -> tuple[float, np.ndarray]:
    """(yaw, shift) of the canonical frame of a state, computed here: heading of the base x axis, base x-y."""
    x_axis = Rotation.from_rotvec(state[3:6]).apply([1.0, 0.0, 0.0])
    return float(np.arctan2(x_axis[1], x_axis[0])), np.array([state[0], state[1], 0.0])


def assert_same_states(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    """Equal whole-body states: positions and joint DOFs elementwise, base rotations as matrices (rotvecs may wrap)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    assert a.shape == b.shape
    np.testing.assert_allclose(a[:, 0:3], b[:, 0:3], atol=atol)
    np.testing.assert_allclose(Rotation.from_rotvec(a[:, 3:6]).as_matrix(), Rotation.from_rotvec(b[:, 3:6]).as_matrix(),
                               atol=atol)
    np.testing.assert_allclose(a[:, 6:], b[:, 6:], atol=atol)

"""Kinematics tests: every check compares against an independent oracle.

Oracles: skeleton_fk.py (numpy FK straight from the Skeleton) for the Pinocchio model built from a
skeleton; pin.forwardKinematics / pin.computeFrameJacobian for the CasADi FK; central finite
differences for Jacobians and Hessians; scipy's Rotation for the exp-map.
"""

from __future__ import annotations

import glob

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from _data import require_data
from scipy.spatial.transform import Rotation

from trajopt_nlp import load_motion
from trajopt_nlp.data.asf_amc import read_asf
from trajopt_nlp.data.skeleton import Bone, Skeleton
from trajopt_nlp.kinematics import (
    HAND_FRAMES,
    KEY_FRAMES,
    KinematicModel,
    SymbolicKinematics,
    expmap_so3,
    skeleton_fk,
    so3_right_jacobian,
)
from trajopt_nlp.kinematics.symbolic import EXPMAP_SERIES_THRESHOLD

ACTORS = ("bd", "bk", "dg", "mm", "tr")
FK_TOL = 1e-9  # m
MODELS = ("asf", "erd_human", "mogaze")


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def mm_clip():
    """A real HDM05 clip (actor mm, a right-hand reach), every 4th frame."""
    amc = sorted(glob.glob(str(require_data("hdm05/mm") / "HDM_mm_grabHighR_*.amc")))
    if not amc:
        pytest.fail("no HDM_mm_grabHighR clip in shared data")
    m = load_motion(amc[0])
    return m.skeleton, m.states[::4]


@pytest.fixture(scope="module")
def models(mm_clip) -> dict[str, tuple[KinematicModel, SymbolicKinematics]]:
    built = {
        "asf": KinematicModel.from_skeleton(mm_clip[0]),
        "erd_human": KinematicModel.example_human(),
        "mogaze": KinematicModel.from_urdf(require_data("mogaze/human.urdf")),
    }
    return {k: (km, SymbolicKinematics(km)) for k, km in built.items()}


def _states(name: str, km: KinematicModel, mm_clip, n_random: int = 6, seed: int = 0) -> np.ndarray:
    """Random states (large angles, plus rotation vectors exactly 0 and tiny) and, for ASF, real ones."""
    rng = np.random.default_rng(seed)
    s = [km.random_state(rng, angle=2.5) for _ in range(n_random)]
    zero = km.random_state(rng)
    tiny = km.random_state(rng)
    for b in km.layout.blocks:
        if b.kind == "rotvec":
            zero[b.slice] = 0.0
            tiny[b.slice] = 1e-7 * rng.standard_normal(3)
    s += [zero, tiny]
    if name == "asf":
        s += list(mm_clip[1][:: max(1, len(mm_clip[1]) // 8)])
    return np.asarray(s)


def _fd_jacobian(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))).ravel() / (2 * h))
    return np.stack(cols, axis=-1)


# ---------------------------------------------------------------- Pinocchio model vs skeleton FK
def test_skeleton_model_matches_skeleton_fk(mm_clip, models):
    """Every bone joint and tip of the Pinocchio model of the HDM05 skeleton, on real and random frames."""
    skel, real = mm_clip
    km = models["asf"][0]
    rng = np.random.default_rng(1)
    states = np.concatenate([real, [km.random_state(rng, angle=3.0, length=1.0) for _ in range(10)]])
    joints, tips = skeleton_fk(skel, states)
    names = [km.bone_frame(b) for b in skel.bone_names] + [km.tip_frame(b) for b in skel.bone_names]
    ref = np.stack([joints[b] for b in skel.bone_names] + [tips[b] for b in skel.bone_names], axis=1)
    got = km.frame_positions(states, names)
    assert got.shape == ref.shape
    assert np.abs(got - ref).max() <= FK_TOL
    # the base frame is the base translation, and the semantic frames are where the scheme says
    sem = km.frame_positions(
        states, ["base", "right_wrist", "left_elbow", "right_knee", "head", "right_hand"]
    )
    for k, ref_k in enumerate(
        [joints["base"], joints["rwrist"], joints["lradius"], joints["rtibia"], tips["head"], tips["rhand"]]
    ):
        assert np.abs(sem[:, k] - ref_k).max() <= FK_TOL


def test_the_reporting_fk_is_the_skeleton_model_and_matches_the_numpy_oracle(mm_clip):
    """world_positions / bone_positions (what predictions, evaluation and plots use) against skeleton_fk,
    one model per skeleton object."""
    from trajopt_nlp.kinematics import bone_positions, kinematic_model, world_positions
    from trajopt_nlp.kinematics.skeleton_fk import semantic_positions

    skel, real = mm_clip
    km = kinematic_model(skel)
    assert kinematic_model(skel) is km
    states = np.concatenate([real, [km.random_state(np.random.default_rng(2), angle=3.0) for _ in range(5)]])
    joints, tips = bone_positions(skel, states)
    ref_j, ref_t = skeleton_fk(skel, states)
    assert joints.keys() == ref_j.keys() and tips.keys() == ref_t.keys()
    for b in ref_j:
        assert np.abs(joints[b] - ref_j[b]).max() <= FK_TOL
    for b in ref_t:
        assert np.abs(tips[b] - ref_t[b]).max() <= FK_TOL
    got = world_positions(skel, states, KEY_FRAMES)
    assert got.shape == (len(states), len(KEY_FRAMES), 3)
    assert np.abs(got - semantic_positions(skel, states, KEY_FRAMES)).max() <= FK_TOL
    assert world_positions(skel, states[0], ("right_wrist",)).shape == (1, 1, 3)
    from dataclasses import replace

    other = replace(skel, name="copy")  # another object: its own model
    assert kinematic_model(other) is not km


@pytest.mark.parametrize("names", [("Spine", "Spine_end", "Arm"), ("universe", "neck", "arm"),
                                   ("head", "head_joint", "arm")])
def test_bone_and_tip_frames_are_unique_when_bone_names_collide(names):
    """A bone named like another's tip frame, like Pinocchio's 'universe' or like a renamed semantic bone gets
    its own frame (found in review: the drawn joints were up to 1 m off)."""
    from trajopt_nlp.kinematics import bone_positions

    xyz = ("x", "y", "z")
    a, b, c = names
    skel = Skeleton("collide", (Bone(a, None, np.array([0, 0, 0.1]), dofs=xyz, end_offset=np.array([0, 0, 0.2])),
                                Bone(b, a, np.array([0, 0, 0.3]), dofs=xyz, end_offset=np.array([0, 0, 0.1])),
                                Bone(c, a, np.array([0.2, 0, 0.3]), dofs=xyz, end_offset=np.array([0.3, 0, 0]))))
    km = KinematicModel.from_skeleton(skel)
    frames = [km.bone_frame(n) for n in names] + [km.tip_frame(n) for n in names]
    assert len(set(frames)) == len(frames) and "universe" not in frames
    states = np.random.default_rng(3).uniform(-1, 1, (4, skel.layout().dim))
    joints, tips = bone_positions(skel, states)
    ref_j, ref_t = skeleton_fk(skel, states)
    for n in names:
        assert np.abs(joints[n] - ref_j[n]).max() <= FK_TOL and np.abs(tips[n] - ref_t[n]).max() <= FK_TOL


def test_skeleton_model_structure(models):
    km = models["asf"][0]
    assert km.frame_scheme == "asf"
    assert all(km.has_frame(f) for f in KEY_FRAMES)
    assert km.bone_frame("head") == "head_joint" and km.tip_frame("head") == "head_end"  # "head" is semantic
    assert km.model.nv == km.dim  # one velocity per state entry
    assert km.model.nq == km.dim + sum(b.kind == "rotvec" for b in km.layout.blocks)  # quaternions: 4 for 3
    # a 2-DOF bone is two aligned revolute joints, the one nearest the parent being dofs[-1]
    rhand = km.model.getJointId("rhand_rz"), km.model.getJointId("rhand_rx")
    assert km.model.parents[rhand[1]] == rhand[0]
    assert km.model.joints[rhand[0]].shortname() == "JointModelRZ"


def test_state_to_q(models):
    km = models["asf"][0]
    s = km.random_state(np.random.default_rng(2))
    q = km.state_to_q(s)
    assert q.shape == (km.model.nq,)
    np.testing.assert_allclose(q[:3], s[:3])
    np.testing.assert_allclose(Rotation.from_quat(q[3:7]).as_rotvec(), s[3:6], atol=1e-12)  # x, y, z, w
    with pytest.raises(ValueError):
        km.state_to_q(s[:-1])


# ---------------------------------------------------------------- symbolic FK vs Pinocchio
@pytest.mark.parametrize("name", MODELS)
def test_symbolic_fk_matches_pinocchio(name, models, mm_clip):
    km, sym = models[name]
    frames = [f.name for f in km.model.frames if f.name != "universe"]
    fk = sym.fk_function(frames)
    err = 0.0
    for s in _states(name, km, mm_clip):
        got = np.asarray(fk(s)).T
        err = max(err, np.abs(got - km.frame_positions(s, frames)).max())
    assert err <= FK_TOL


@pytest.mark.parametrize("name", MODELS)
def test_compiled_fk_matches_pinocchio_and_the_symbolic_reverse_sweeps(name, models, mm_clip, tmp_path, monkeypatch):
    """The generated-C kinematics of the per-iterate Functions: positions against Pinocchio, reverse sweeps for
    1-3 directions against CasADi's on the SX graph; without a compiler, the SX Function itself."""
    monkeypatch.setenv("TRAJOPT_NLP_CACHE", str(tmp_path))
    km, sym = models[name]
    frames = km.key_frames()
    fk, hand = sym.fk_function(frames), sym.frame_function(frames[0])
    fast_fk, fast_hand = sym.compiled(fk), sym.compiled(hand, reverse=3)
    assert fast_fk.class_name() == "External" and sym.compiled(fk) is fast_fk
    rng = np.random.default_rng(4)
    s_mx = ca.MX.sym("s", km.dim)
    for s in _states(name, km, mm_clip, n_random=3):
        np.testing.assert_allclose(np.asarray(fast_fk(s)).T, km.frame_positions(s, frames), atol=FK_TOL)
        for k in (1, 3):
            seeds = ca.DM(rng.standard_normal((3, k)))
            got, want = (np.asarray(ca.Function("a", [s_mx], [ca.jtimes(f(s_mx)[0], s_mx, seeds, True)])(s))
                         for f in (fast_hand, hand))
            np.testing.assert_allclose(got, want, atol=1e-12 * max(1.0, np.abs(want).max()))
        # and the independent oracle: the reverse sweep's J v against central differences of Pinocchio's FK
        jt = np.asarray(ca.Function("jt", [s_mx], [ca.jtimes(fast_hand(s_mx)[0], s_mx, ca.DM.eye(3), True)])(s))
        v, h = rng.standard_normal(km.dim), 1e-6
        fd = (km.frame_positions(s + h * v, frames[:1]) - km.frame_positions(s - h * v, frames[:1]))[0] / (2 * h)
        np.testing.assert_allclose(jt.T @ v, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
    from trajopt_nlp.native import CBuild

    monkeypatch.setattr(CBuild, "compiler", staticmethod(lambda: None))
    fresh = SymbolicKinematics(km)
    with pytest.warns(RuntimeWarning, match="compiled kinematics unavailable"):
        assert fresh.compiled(fresh.fk_function(frames)) is fresh.fk_function(frames)


@pytest.mark.parametrize("name", MODELS)
def test_symbolic_rotation_matches_pinocchio(name, models, mm_clip):
    km, sym = models[name]
    for s in _states(name, km, mm_clip, n_random=3):
        frames = km.key_frames()
        for f, pl in zip(frames, km.frame_placements(s, frames), strict=True):
            np.testing.assert_allclose(np.asarray(sym.rotation(s, f)), pl.rotation, atol=1e-12)


def test_symbolic_accepts_sx_mx_and_numbers(models):
    km, sym = models["erd_human"]
    s = km.random_state(np.random.default_rng(3))
    ref = km.frame_positions(s, [HAND_FRAMES["right"]])[0]
    x_mx, x_sx = ca.MX.sym("x", km.dim), ca.SX.sym("x", km.dim)
    p_mx, p_sx = sym.position(x_mx, "right_wrist"), sym.position(x_sx, "right_wrist")
    assert isinstance(p_mx, ca.MX) and isinstance(p_sx, ca.SX)
    for p, x in ((p_mx, x_mx), (p_sx, x_sx)):
        np.testing.assert_allclose(np.asarray(ca.Function("f", [x], [p])(s)).ravel(), ref, atol=FK_TOL)
    fk = sym.fk_function()
    assert fk is sym.fk_function()  # cached
    assert fk.name_in() == ["s"] and fk.name_out() == ["p"]
    assert fk.size_out(0) == (3, len(km.key_frames()))
    assert km.key_frames()[0] == HAND_FRAMES["right"]


def test_pinocchio_casadi_agrees(models, mm_clip):
    try:
        import pinocchio.casadi as cpin
    except ImportError:
        pytest.skip(
            "pinocchio.casadi is not in this pin wheel (PyPI pin has no CasADi bindings, "
            "pinocchio issue #2759)"
        )
    for name in MODELS:
        km, sym = models[name]
        cmodel = cpin.Model(km.model)
        cdata = cmodel.createData()
        cq = ca.SX.sym("q", km.model.nq)
        cpin.forwardKinematics(cmodel, cdata, cq)
        cpin.updateFramePlacements(cmodel, cdata)
        frames = km.key_frames()
        f = ca.Function("f", [cq], [ca.horzcat(*[cdata.oMf[km.frame_id(n)].translation for n in frames])])
        for s in _states(name, km, mm_clip, n_random=3):
            np.testing.assert_allclose(
                np.asarray(f(km.state_to_q(s))), np.asarray(sym.positions(s, frames)), atol=FK_TOL
            )


# ---------------------------------------------------------------- derivatives
def test_right_jacobian():
    """so3_right_jacobian against finite differences of scipy's exp/log and against pin.Jexp3."""
    rng = np.random.default_rng(4)
    for w in [
        np.zeros(3),
        1e-6 * rng.standard_normal(3),
        rng.standard_normal(3),
        3.0 * rng.standard_normal(3),
    ]:
        r0 = Rotation.from_rotvec(w)
        fd = _fd_jacobian(lambda x, r0=r0: (r0.inv() * Rotation.from_rotvec(x)).as_rotvec(), w)
        np.testing.assert_allclose(so3_right_jacobian(w), fd, atol=1e-8)
        np.testing.assert_allclose(so3_right_jacobian(w), pin.Jexp3(w), atol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_jacobian_matches_pinocchio_and_fd(name, models, mm_clip):
    km, sym = models[name]
    frames = km.key_frames()
    p = sym.fk_function(frames)(sym.s)
    jac = ca.Function("dfk", [sym.s], [ca.jacobian(ca.vec(p), sym.s)])
    err_pin = err_fd = 0.0
    for s in _states(name, km, mm_clip, n_random=3)[::2]:
        j_ca = np.asarray(jac(s)).reshape(3, len(frames), km.dim, order="F")  # vec stacks columns
        j_pin = np.stack([km.frame_jacobian(s, f) for f in frames], axis=1)
        # frame_positions is [F, 3]; its C-order ravel is the column-major vec of the 3 x F matrix
        j_fd = _fd_jacobian(lambda x: km.frame_positions(x, frames), s).reshape(
            3, len(frames), km.dim, order="F"
        )
        err_pin = max(err_pin, np.abs(j_ca - j_pin).max())
        err_fd = max(err_fd, np.abs(j_ca - j_fd).max())
    assert err_pin <= 1e-9
    assert err_fd <= 1e-6


@pytest.mark.parametrize("name", ["asf", "mogaze"])
def test_hessian_finite_difference(name, models, mm_clip):
    """Hessian of a random weighted sum of key-frame coordinates vs central differences of its gradient."""
    km, sym = models[name]
    rng = np.random.default_rng(5)
    frames = km.key_frames()
    wts = rng.standard_normal((3, len(frames)))
    obj = ca.sum1(ca.sum2(wts * sym.fk_function(frames)(sym.s)))
    hess, grad = ca.hessian(obj, sym.s)
    f = ca.Function("f", [sym.s], [grad, hess])
    for s in _states(name, km, mm_clip, n_random=2)[[0, -1, -2, -3]]:  # random, (real,) tiny and zero rotvecs
        g, h = (np.asarray(v) for v in f(s))
        assert np.all(np.isfinite(h))
        h_fd = _fd_jacobian(lambda x: np.asarray(f(x)[0]).ravel(), s, h=1e-5)
        np.testing.assert_allclose(h, h.T, atol=1e-12)
        assert np.abs(h - h_fd).max() <= 1e-6 * max(1.0, np.abs(h).max())


EXPMAP_ANGLES = [
    0.0,
    1e-8,
    1e-4,
    np.sqrt(EXPMAP_SERIES_THRESHOLD) * (1 - 1e-9),
    np.sqrt(EXPMAP_SERIES_THRESHOLD) * (1 + 1e-9),
    1.0,
    np.pi - 1e-6,
    np.pi,
    np.pi + 1e-3,
    5.0,
]


@pytest.fixture(scope="module")
def expmap_functions():
    w = ca.SX.sym("w", 3)
    c = ca.SX.sym("c", 9)
    r = ca.vec(expmap_so3(w))
    obj = ca.dot(c, r)
    return (
        ca.Function("R", [w], [r]),
        ca.Function("J", [w], [ca.jacobian(r, w)]),
        ca.Function("gH", [w, c], [ca.gradient(obj, w), ca.hessian(obj, w)[0]]),
    )


@pytest.mark.parametrize("angle", EXPMAP_ANGLES)
def test_expmap(angle, expmap_functions):
    """Value vs scipy, gradient vs finite differences of scipy, Hessian finite and vs FD of the gradient."""
    f_r, f_j, f_gh = expmap_functions
    rng = np.random.default_rng(int(angle * 1e6) % 2**31)
    u = rng.standard_normal(3)
    w = angle * u / np.linalg.norm(u)
    scipy_r = lambda x: Rotation.from_rotvec(x).as_matrix().ravel(order="F")  # noqa: E731 (column-major like ca.vec)
    np.testing.assert_allclose(np.asarray(f_r(w)).ravel(), scipy_r(w), atol=1e-14)
    np.testing.assert_allclose(np.asarray(f_j(w)), _fd_jacobian(scipy_r, w), atol=1e-8)
    c = rng.standard_normal(9)
    g, h = (np.asarray(v) for v in f_gh(w, c))
    assert np.all(np.isfinite(g)) and np.all(np.isfinite(h))
    h_fd = _fd_jacobian(lambda x: np.asarray(f_gh(x, c)[0]).ravel(), w, h=1e-5)
    np.testing.assert_allclose(h, h_fd, atol=1e-7)


def test_expmap_mx_and_rotation_property():
    w = ca.MX.sym("w", 3)
    f = ca.Function("R", [w], [expmap_so3(w)])
    r = np.asarray(f([0.3, -1.2, 2.0]))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(r, Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix(), atol=1e-14)


# ---------------------------------------------------------------- URDF models and frame schemes
def test_urdf_layouts(models):
    erd, mog = models["erd_human"][0], models["mogaze"][0]
    assert erd.frame_scheme == "urdf_example_robot_data" and mog.frame_scheme == "urdf_mogaze"
    for km in (erd, mog):
        assert km.layout.names[:2] == ["base.translation", "base.rotation"]
        assert km.dim == km.model.nv and km.model.nq == km.dim + 1
        assert all(km.has_frame(f) for f in KEY_FRAMES)
        assert not km.has_frame("head") and not km.has_frame("right_hand")
    kinds = {b.kind for b in mog.layout.blocks[2:]}
    assert kinds == {"angles", "prismatic"}
    assert mog.layout.block("rElbowTransX").kind == "prismatic"
    assert mog.layout.block("rElbowRotY").axes == ("y",)
    # MoGaze: bone lengths are prismatic states; the wrist sits at the sum of the arm's prismatic offsets
    s = np.zeros(mog.dim)
    s[mog.layout.block("rElbowTransX").start] = 0.3
    s[mog.layout.block("rWristTransX").start] = 0.25
    p = mog.frame_positions(s, ["right_elbow", "right_wrist"])
    np.testing.assert_allclose(p[1] - p[0], [0.25, 0.0, 0.0], atol=1e-12)
    # the erd human stands along +Y in its own frame: wrist below shoulder at the neutral state
    pe = erd.frame_positions(np.zeros(erd.dim), ["right_shoulder", "right_wrist"])
    assert pe[1, 1] < pe[0, 1] - 0.4


def _chain(names: list[str]) -> Skeleton:
    bones, parent = [], None
    for n in names:
        bones.append(
            Bone(
                n,
                parent,
                np.array([0.0, 0.0, 0.1]) if parent else np.zeros(3),
                dofs=("x", "y", "z"),
                end_offset=np.array([0.0, 0.0, 0.1]),
            )
        )
        parent = n
    return Skeleton("chain", tuple(bones))


@pytest.mark.parametrize(
    "scheme,names,shoulder",
    [
        ("bvh_cmu", ["LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase"], "LeftArm"),
        (
            "bvh_bvh11",
            ["LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers"],
            "LeftShoulder",
        ),
    ],
)
def test_bvh_frame_schemes(scheme, names, shoulder):
    """The two CMU BVH namings use 'LeftShoulder' for different bones; the scheme is chosen as a whole."""
    km = KinematicModel.from_skeleton(_chain(names))
    assert km.frame_scheme == scheme
    s = km.random_state(np.random.default_rng(6))
    p = km.frame_positions(
        s, ["left_shoulder", km.bone_frame(shoulder), "left_hand", km.tip_frame(names[-1])]
    )
    np.testing.assert_allclose(p[0], p[1], atol=1e-14)
    np.testing.assert_allclose(p[2], p[3], atol=1e-14)


def test_bvh_skeleton_if_loader_present():
    pytest.importorskip("trajopt_nlp.data.bvh", reason="BVH loader not in this checkout")
    m = load_motion(require_data("cmu/131_01.bvh"))
    km = KinematicModel.from_skeleton(m.skeleton)
    assert all(km.has_frame(f) for f in KEY_FRAMES), km.frame_scheme
    states = m.states[:: max(1, len(m) // 10)]
    joints, tips = skeleton_fk(m.skeleton, states)
    bones = m.skeleton.bone_names
    got = km.frame_positions(states, [km.bone_frame(b) for b in bones] + [km.tip_frame(b) for b in bones])
    ref = np.stack([joints[b] for b in bones] + [tips[b] for b in bones], axis=1)
    assert np.abs(got - ref).max() <= FK_TOL


# ---------------------------------------------------------------- plausibility on shared data
@pytest.mark.data
@pytest.mark.parametrize("actor", ACTORS)
def test_hdm05_plausible(actor):
    """Body height, femur length and floor contact of each actor, through the Pinocchio model."""
    skel = read_asf(require_data(f"hdm05/{actor}/HDM_{actor}.asf")).skeleton
    for femur in ("lfemur", "rfemur"):
        assert 0.35 <= skel.bone(femur).length <= 0.5
    amc = sorted(glob.glob(str(require_data(f"hdm05/{actor}") / f"HDM_{actor}_grabHighR_*.amc")))
    assert amc, f"no grabHighR clip for actor {actor}"
    m = load_motion(amc[0])
    km = KinematicModel.from_skeleton(m.skeleton)
    p = km.frame_positions(m.states, ["head", km.tip_frame("ltoes"), km.tip_frame("rtoes")])
    height = p[0, 0, 2] - p[0, 1:, 2].min()  # first frame: standing before the reach
    assert 1.5 <= height <= 2.0
    assert abs(p[:, 1:, 2].min()) <= 0.1  # the feet touch the floor (z = 0) during the clip


def test_torch_fk_matches_numpy_fk_for_every_semantic_frame(mm_clip):
    """TorchSkeletonFK (training's position loss, torch baseline) against the numpy skeleton FK."""
    import torch

    from trajopt_nlp.kinematics.frames import FRAME_SCHEMES
    from trajopt_nlp.kinematics.skeleton_fk import semantic_positions
    from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK

    skeleton, clip_states = mm_clip
    frames = tuple(FRAME_SCHEMES["asf"])
    rng = np.random.default_rng(4)
    states = clip_states[::10] + rng.normal(scale=0.3, size=clip_states[::10].shape)
    fk = TorchSkeletonFK(skeleton)
    got = fk.positions(torch.as_tensor(states), frames).numpy()
    expected = semantic_positions(skeleton, states, frames)
    assert got.shape == expected.shape == (len(states), len(frames), 3)
    assert np.abs(got - expected).max() < 1e-12
    one = fk.position(torch.as_tensor(states), "left_ankle").numpy()
    assert np.array_equal(one, got[:, frames.index("left_ankle")])

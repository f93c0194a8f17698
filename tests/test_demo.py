"""The first-run demo: the shipped HDM05 excerpt, ``trajopt-nlp predict`` on it, and its PNG/GIF.

Oracles: the original clip in ../shared/data (the excerpt must be its frames, unchanged), the numpy
skeleton FK (``semantic_positions``, not the Pinocchio kinematics the predictor uses) for the body
and the hand, PIL for the written images, and matplotlib's own axes limits for the equal scale.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _data import require_data
from PIL import Image

from trajopt_nlp.cli import main
from trajopt_nlp.data import load_motion
from trajopt_nlp.demo import DEMO_AMC, DEMO_ASF, DEMO_DIR, FRAMES, SOURCE_CLIP, START, demo_motion, write_excerpt
from trajopt_nlp.kinematics.skeleton_fk import semantic_positions
from trajopt_nlp.plotting import facing_azimuth, prediction_figure, write_prediction_gif
from trajopt_nlp.predictor import REACH_ELEVATION_DEG, REACH_FRACTION, Predictor

STEPS = 24  # 1 s at the model's 24 Hz


def test_excerpt_is_the_source_clip_trimmed(shared_data, tmp_path) -> None:
    """Regenerating from the original data gives the shipped files byte for byte, and the same states."""
    amc, asf = write_excerpt(require_data("hdm05"), tmp_path)
    assert amc.name == DEMO_AMC.name and asf.name == DEMO_ASF.name
    assert amc.read_bytes() == DEMO_AMC.read_bytes()
    assert asf.read_bytes() == DEMO_ASF.read_bytes() == (shared_data / "hdm05" / SOURCE_CLIP).parent.joinpath(
        asf.name).read_bytes()
    source = load_motion(shared_data / "hdm05" / SOURCE_CLIP)
    demo = demo_motion()
    assert demo.fps == source.fps == 120.0 and len(demo) == FRAMES
    np.testing.assert_array_equal(demo.states, source.states[START:START + FRAMES])
    with pytest.raises(ValueError, match="does not fit"):
        write_excerpt(shared_data / "hdm05", tmp_path / "x", start=len(source) - 10, frames=20)


def test_excerpt_is_small_and_attributed() -> None:
    assert DEMO_AMC.stat().st_size + DEMO_ASF.stat().st_size < 200_000
    readme = (DEMO_DIR / "README.md").read_text(encoding="utf-8")
    for needed in ("CC BY-SA 3.0", "Müller", "Röder", "Clausen", "Eberhardt", "Krüger", "Weber", "CG-2007-2",
                   "HDM_dg_grabHighR_012_120.amc", "trimmed", "python -m trajopt_nlp.demo"):
        assert needed in readme, needed
    licence = (DEMO_DIR / "LICENSE").read_text(encoding="utf-8")  # the licence file beside the data
    for needed in ("CC BY-SA 3.0", "creativecommons.org/licenses/by-sa/3.0", "Müller", "CG-2007-2", DEMO_AMC.name,
                   DEMO_ASF.name, "trimmed"):
        assert needed in licence, needed
    assert "CC BY-SA 3.0" in DEMO_AMC.read_text(encoding="latin-1").splitlines()[1]


def test_demo_observation_stands_upright() -> None:
    """The observed second is a standing person: pelvis at standing height, head 0.65 m or more above it."""
    m = demo_motion()
    p = semantic_positions(m.skeleton, m.states, ("base", "head", "right_ankle", "left_ankle"))
    assert np.ptp(p[:, 0, 2]) < 0.03 and p[:, 0, 2].min() > 0.9
    assert (p[:, 1, 2] - p[:, 0, 2]).min() > 0.65
    assert p[:, 2:, 2].min() > -0.05  # feet on the floor, not below it


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """``trajopt-nlp predict`` with no file, once: its stdout, JSON, PNG and GIF."""
    out = tmp_path_factory.mktemp("demo")
    png, gif, js = out / "p.png", out / "p.gif", out / "p.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["predict", "--out", str(png), "--gif", str(gif), "--json", str(js)]) == 0
    return buf.getvalue(), json.loads(js.read_text()), png, gif


def test_predict_demo_stays_upright_and_reaches_the_goal(demo_run) -> None:
    text, res, _, _ = demo_run
    assert "demo clip" in text and "CC BY-SA 3.0" in text and "status: solved" in text
    m = demo_motion().resample(24.0)
    sk, obs = m.skeleton, m.states[-24:]
    frames = ("base", "head", "right_wrist", "right_elbow", "right_shoulder", "left_shoulder")
    po = semantic_positions(sk, obs, frames)
    states = np.asarray(res["states"])
    assert states.shape == (STEPS, obs.shape[1])
    pp = semantic_positions(sk, states, frames)
    goal = np.asarray(res["goal"])
    # the default goal: REACH_FRACTION arm lengths from the shoulder, REACH_ELEVATION_DEG up, straight ahead
    sh, el, wr = po[-1, 4], po[-1, 3], po[-1, 2]
    d = goal - sh
    arm = np.linalg.norm(el - sh) + np.linalg.norm(wr - el)
    assert np.linalg.norm(d) == pytest.approx(REACH_FRACTION * arm, rel=1e-9)
    assert np.degrees(np.arcsin(d[2] / np.linalg.norm(d))) == pytest.approx(REACH_ELEVATION_DEG, abs=1e-6)
    lateral = po[-1, 5] - po[-1, 4]
    assert abs(np.dot(d[:2], lateral[:2])) < 1e-9  # straight ahead of the shoulder line...
    facing = np.radians(facing_azimuth(sk, obs[-1:]))  # ...on the side the body faces (all limbs' left-right)
    assert np.dot(d[:2] / np.linalg.norm(d[:2]), [np.cos(facing), np.sin(facing)]) > np.cos(np.radians(45))
    assert np.linalg.norm(goal - wr) > 0.25  # a real reach away from where the hand is
    # the hand gets there (numpy FK of the returned states), the GRU alone does not
    assert np.linalg.norm(pp[-1, 2] - goal) < 0.01
    gru = semantic_positions(sk, np.asarray(res["gru_states"]), ("right_wrist",))[-1, 0]
    assert np.linalg.norm(gru - goal) > 0.2
    # the body stays upright: pelvis height within 3 cm of the last observed, head well above the pelvis
    z0 = po[-1, 0, 2]
    assert np.abs(pp[:, 0, 2] - z0).max() < 0.03
    assert (pp[:, 1, 2] - pp[:, 0, 2]).min() > 0.95 * (po[-1, 1, 2] - po[-1, 0, 2])
    assert np.linalg.norm(pp[:, 0, :2] - po[-1, 0, :2], axis=1).max() < 0.3  # no walking off


def test_predict_writes_png_and_gif(demo_run) -> None:
    _, _, png, gif = demo_run
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] > 1000 and im.size[1] > 400
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.is_animated
        assert im.n_frames == 24 + STEPS  # the observed second, then the predicted one


@pytest.fixture(scope="module")
def demo_prediction():
    pred = Predictor.load()
    m = demo_motion().resample(pred.fps)
    obs = m.states[-24:]
    return m.skeleton, obs, pred.predict(obs, goal=pred.default_goal(obs, m.skeleton), skeleton=m.skeleton)


def test_prediction_axes_have_one_scale(demo_prediction, tmp_path) -> None:
    """Every panel: one metre is as long on x, y and z (limits' spans proportional to the box aspect)."""
    sk, obs, res = demo_prediction
    fig = prediction_figure(sk, obs, res, None, times=(0.5, 1.0))
    axes = [ax for ax in fig.axes if ax.name == "3d"]
    assert len(axes) == 2
    pts = semantic_positions(sk, np.concatenate([obs, res.states, res.gru_states]), ("head", "right_wrist"))
    for ax in axes:
        spans = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
        scale = spans / np.asarray(ax.get_box_aspect())
        np.testing.assert_allclose(scale, scale[0], rtol=1e-9)
        assert ax.get_zlim()[0] <= 0.0 <= pts[..., 2].min() and ax.get_zlim()[1] >= pts[..., 2].max()
        assert ax.get_xlim()[0] <= res.goal[0] <= ax.get_xlim()[1]
        assert ax.get_ylim()[0] <= res.goal[1] <= ax.get_ylim()[1]
        assert spans[2] > 1.6  # the whole standing person, floor to head


@pytest.mark.parametrize("horizon_s", [0.5, 2.0])
def test_panels_span_the_horizon_to_the_goal(demo_prediction, horizon_s: float) -> None:
    """The default panels are a quarter, half, three quarters and all of the horizon: the last one shows the hand
    at the goal whatever the horizon (they were fixed at 0.25-1 s, so a 2 s prediction never showed the reach)."""
    sk, obs, _ = demo_prediction
    pred = Predictor.load()
    res = pred.predict(obs, goal=pred.default_goal(obs, sk), skeleton=sk, horizon_s=horizon_s)
    fig = prediction_figure(sk, obs, res)
    titles = [ax.get_title() for ax in fig.axes if ax.name == "3d"]
    assert titles == [f"t = +{f * horizon_s:.2f} s" for f in (0.25, 0.5, 0.75, 1.0)]
    assert len(res.states) == round(horizon_s * pred.fps)


def _overflow_px(fig) -> float:
    """How far (pixels) the widest 3D panel's drawing (box, ticks, labels) reaches past its own panel."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    out = 0.0
    for ax in (a for a in fig.axes if a.name == "3d"):
        box, pos = ax.get_tightbbox(canvas.get_renderer()), ax.get_position().transformed(fig.transFigure)
        out = max(out, pos.x0 - box.x0, box.x1 - pos.x1)
    return out


def _zoom(ax) -> float:
    """The zoom of a 3D axes' box (its aspect's length against the same aspect at zoom 1)."""
    a = np.array(ax.get_box_aspect())
    ax.set_box_aspect(tuple(a), zoom=1.0)
    zoom = float(np.linalg.norm(a) / np.linalg.norm(ax.get_box_aspect()))
    ax.set_box_aspect(tuple(a), zoom=zoom)  # as it was
    return zoom


def test_panels_keep_their_height_labels_inside_for_narrow_and_wide_scenes(demo_prediction) -> None:
    """A scene wider than the demo's (a bk reach to the floor, 1.5 s) drawn at the demo's zoom pushed its height
    labels into the next panel and out of the figure; each figure now takes the largest zoom that fits: the
    demo's 1.3, the wide one less."""
    from trajopt_nlp.plotting import ZOOMS

    sk, obs, res = demo_prediction
    narrow = prediction_figure(sk, obs, res)
    assert _overflow_px(narrow) <= 1
    assert all(_zoom(ax) == pytest.approx(ZOOMS[0]) for ax in narrow.axes if ax.name == "3d")
    pred = Predictor.load()
    m = load_motion(require_data("hdm05/bk/HDM_bk_depositFloorR_010_120.amc")).resample(pred.fps)
    o, truth = m.states[24:48], m.states[48:84]
    wide_res = pred.predict(o, goal=pred.key_joint_positions(m.skeleton, truth[-1:])["right_wrist"][0],
                            skeleton=m.skeleton, horizon_s=1.5)
    wide = prediction_figure(m.skeleton, o, wide_res, truth)
    assert _overflow_px(wide) <= 1
    assert all(_zoom(ax) < ZOOMS[0] for ax in wide.axes if ax.name == "3d")
    for ax in (a for a in wide.axes if a.name == "3d"):  # at the demo's zoom it did not fit
        ax.set_box_aspect(ax.get_box_aspect(), zoom=ZOOMS[0])
    assert _overflow_px(wide) > 10


def test_show_panels_keep_their_height_labels_inside_the_figure() -> None:
    """``show``'s panels at the zoom they had (1.1) put the first panel's height label out of the figure on a
    narrow (standing) body; the figure now takes the largest zoom up to 1.1 that fits."""
    from trajopt_nlp.demo import demo_motion
    from trajopt_nlp.plotting import skeleton_frames_figure

    fig = skeleton_frames_figure(demo_motion(), None)
    assert _overflow_px(fig) <= 1
    for ax in (a for a in fig.axes if a.name == "3d"):
        ax.set_box_aspect(ax.get_box_aspect(), zoom=1.1)
    assert _overflow_px(fig) > 1


def test_gif_frames_follow_observed_then_predicted(demo_prediction, tmp_path) -> None:
    sk, obs, res = demo_prediction
    short = obs[-6:]
    out = write_prediction_gif(sk, short, res, None, tmp_path / "a.gif", fps=12)
    with Image.open(out) as im:
        assert im.n_frames == len(short) + len(res.states)
        assert im.info["duration"] == pytest.approx(1000 / 12, abs=10)  # GIF stores centiseconds

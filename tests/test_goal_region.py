"""Goal regions (``trajopt_nlp.goal_region``): the cheapest goal point of a box, against point solves over it."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from trajopt_nlp.demo import demo_motion
from trajopt_nlp.goal_region import GoalBox, predict_goal_region
from trajopt_nlp.predictor import Predictor
from trajopt_nlp.solvers import GOAL_TOL


@pytest.fixture(scope="module")
def setup():
    pred = Predictor.load()
    obs = demo_motion().resample(pred.fps)
    return pred, obs, pred.predict(obs).key_joints["right_wrist"][-1]


def test_a_goal_box_projects_measures_and_refuses_bad_corners() -> None:
    box = GoalBox.from_corners([1, 0, 2, 0, 1, 1])  # either corner order
    assert box.lo == (0.0, 0.0, 1.0) and box.hi == (1.0, 1.0, 2.0)
    np.testing.assert_array_equal(box.project([2.0, 0.5, 0.0]), [1.0, 0.5, 1.0])
    assert box.distance([2.0, 0.5, 0.0]) == pytest.approx(np.sqrt(2)) and box.distance([0.5, 0.5, 1.5]) == 0
    with pytest.raises(ValueError, match="6 finite numbers"):
        GoalBox.from_corners([0, 0, 0, 1, 1])
    with pytest.raises(ValueError, match=r"got \[0.0, 0.0, 0.0, 1.0, 1.0, nan\]"):  # as typed
        GoalBox.from_corners([0, 0, 0, 1, 1, np.nan])
    with pytest.raises(ValueError, match="lower than upper"):
        GoalBox((1, 0, 0), (0, 1, 1))
    with pytest.raises(ValueError, match="finite"):
        GoalBox((0, 0, np.nan), (1, 1, 1))


@pytest.mark.parametrize("seed", [1, 4])
def test_the_region_goal_is_no_costlier_than_any_point_of_the_box(setup, seed: int) -> None:
    """The hand ends in the box (within the goal tolerance), solved, at a V no larger than that of any point of a
    7 x 7 x 7 grid over the box's surface (where the optimum of a box the GRU misses lies) nor of the GRU's end
    projected onto the box, the first guess."""
    pred, obs, end = setup
    rng = np.random.default_rng(seed)
    c = end + rng.normal(scale=0.25, size=3)
    half = rng.uniform(0.05, 0.3, size=3)
    box = GoalBox(tuple(c - half), tuple(c + half))
    assert box.distance(end) > 0.05
    r = predict_goal_region(pred, obs, box)
    assert r.prediction.status == "solved" and r.distance_m <= GOAL_TOL
    assert box.distance(r.goal) == 0.0 and r.solves >= 2
    surface = [np.array(p) for p in itertools.product(*[np.linspace(box.lo[i], box.hi[i], 7) for i in range(3)])
               if np.any(np.isclose(p, box.lo) | np.isclose(p, box.hi))]
    grid = min(pred.predict(obs, goal=p).cost for p in surface)
    naive = pred.predict(obs, goal=box.project(end)).cost
    assert r.prediction.cost <= grid * (1 + 1e-3) + 1e-6
    assert r.prediction.cost < naive * (1 - 1e-3)  # the outer descent gained on its first guess
    # a local optimum: no move of 2 cm along the box from the chosen point lowers V
    for axis, sign in itertools.product(range(3), (-1.0, 1.0)):
        q = box.project(r.goal + sign * 0.02 * np.eye(3)[axis])
        if np.linalg.norm(q - r.goal) > 1e-3:
            assert pred.predict(obs, goal=q).cost >= r.prediction.cost * (1 - 1e-3) - 1e-6
    d = r.to_dict()
    assert d["goal_region"]["goal"] == r.goal.tolist() and d["goal"] == r.goal.tolist()
    assert r.prediction.extra["goal_region"]["lo"] == list(box.lo)  # the plots draw it


def test_a_box_the_gru_already_ends_in_needs_no_push(setup) -> None:
    pred, obs, end = setup
    box = GoalBox(tuple(end - 0.1), tuple(end + 0.1))
    r = predict_goal_region(pred, obs, box)
    assert r.solves == 1 and np.allclose(r.goal, end) and r.prediction.cost < 1e-6
    with pytest.raises(ValueError, match="chooses the goal"):
        predict_goal_region(pred, obs, box, goal=end)
    with pytest.raises(ValueError, match="penalty form"):
        predict_goal_region(pred, obs, box, constraint="hard")
    with pytest.raises(ValueError, match="GoalBox"):
        predict_goal_region(pred, obs, (end - 0.1, end + 0.1))


def test_predict_goal_box_cli(setup, tmp_path, capsys) -> None:
    from trajopt_nlp.cli import main

    _, _, end = setup
    lo, hi = end + [0.15, -0.2, -0.3], end + [0.45, 0.2, -0.25]
    out = tmp_path / "r.json"
    assert main(["predict", "--goal-box", *map(str, [*lo, *hi]), "--json", str(out), "--out",
                 str(tmp_path / "r.png")]) == 0
    got = json.loads(out.read_text())
    assert got["status"] == "solved" and got["goal_region"]["distance_m"] <= GOAL_TOL
    assert "goal region" in capsys.readouterr().out
    assert main(["predict", "--goal-box", *map(str, [*lo, *hi]), "--goal", "0", "0", "1"]) == 2
    # a flat box (a table top, Z0 = Z1) is drawn too (its plot refused the box as an obstacle's)
    flat = [*lo[:2], lo[2], *hi[:2], lo[2]]
    assert main(["predict", "--goal-box", *map(str, flat), "--json", str(out), "--out", str(tmp_path / "f.png")]) == 0
    assert (tmp_path / "f.png").is_file() and json.loads(out.read_text())["goal_region"]["hi"][2] == lo[2]

"""The CLI's problem terms end to end on the shipped model: obstacles and goal sets.

``predict FILE --obstacle sphere ...`` with a sphere placed on the unobstructed goal-conditioned
wrist path must keep every key joint (and the body points between them, by the numpy FK) outside
it with the margin, still reach the goal, and draw it; ``--goals`` must return a posterior.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from trajopt_nlp.cli import main
from trajopt_nlp.demo import DEMO_AMC, DEMO_ASF

FILE = [str(DEMO_AMC), "--asf", str(DEMO_ASF), "--start", "1.0"]


@pytest.fixture(scope="module")
def free(tmp_path_factory) -> dict:
    js = tmp_path_factory.mktemp("free") / "free.json"
    assert main(["predict", *FILE, "--out", str(js.with_suffix(".png")), "--json", str(js)]) == 0
    return json.loads(js.read_text())


def test_a_sphere_on_the_free_path_is_avoided_and_drawn(free, tmp_path, capsys) -> None:
    wrist = np.array(free["key_joints"]["right_wrist"])
    centre, radius, margin = wrist[len(wrist) // 2], 0.06, 0.05
    out, js = tmp_path / "o.png", tmp_path / "o.json"
    assert main(["predict", *FILE, "--obstacle", "sphere", *map(str, centre), str(radius), "--out", str(out),
                 "--json", str(js)]) == 0
    text = capsys.readouterr().out
    res = json.loads(js.read_text())
    assert res["status"] == "solved" and res["goal_error_m"] <= 0.01 and res["solver"] == "newton"
    assert np.allclose(res["goal"], free["goal"])  # the same goal as the free run
    ob = res["obstacles"]
    assert ob["min_distance_m"] >= margin - 1e-3 and ob["gru_min_distance_m"] < 0  # the GRU's path hits it
    for frame, xyz in res["key_joints"].items():  # every key joint at every step, from the JSON
        d = np.linalg.norm(np.array(xyz) - centre, axis=1) - radius
        assert d.min() >= margin - 1e-3, frame
    assert "smallest obstacle distance" in text and out.stat().st_size > 20000


def test_box_and_cylinder_parse_and_bad_obstacles_exit_2(free, tmp_path, capsys) -> None:
    far = ["--obstacle", "box", "5", "5", "0", "6", "6", "2", "--obstacle", "cylinder", "-5", "-5", "0.3", "0", "2"]
    js = tmp_path / "b.json"
    assert main(["predict", *FILE, *far, "--out", str(tmp_path / "b.png"), "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    assert [o["kind"] for o in res["obstacles"]["obstacles"]] == ["box", "cylinder"]
    assert res["obstacles"]["min_distance_m"] > 3.0
    # far away obstacles change nothing that matters: the same reach as without them, to a millimetre
    np.testing.assert_allclose(res["key_joints"]["right_wrist"], free["key_joints"]["right_wrist"], atol=1e-3)
    for bad in (["--margin", "0.1"], ["--tau", "2"]):  # options of something not asked for are refused, not ignored
        assert main(["predict", *FILE, *bad, "--out", str(tmp_path / "x.png")]) == 2
        assert bad[0] in capsys.readouterr().err
    for bad in (["--obstacle", "sphere", "1", "2", "3"], ["--obstacle", "cone", "1", "2"],
                ["--obstacle", "box", "0", "0", "0", "1", "1", "-1"]):
        assert main(["predict", *FILE, *bad, "--out", str(tmp_path / "x.png")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and bad[1] in err, err  # one line naming the obstacle kind


def test_goal_set_returns_a_posterior_and_the_most_probable_prediction(free, tmp_path) -> None:
    g = np.array(free["goal"])
    base = np.array(free["states"][0][:3])
    behind = np.array([2 * base[0] - g[0], 2 * base[1] - g[1], g[2]])  # the goal mirrored through the base
    js = tmp_path / "g.json"
    assert main(["predict", *FILE, "--goals", *map(str, g), *map(str, behind), "--out", str(tmp_path / "g.png"),
                 "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    p = np.array(res["goal_probabilities"])
    assert p.shape == (2,) and abs(p.sum() - 1) < 1e-9 and np.all(p >= 0)
    assert res["best_index"] == int(np.argmin(res["costs"])) == 0  # the reach the motion is heading for
    assert np.allclose(res["best"]["goal"], g) and res["best"]["status"] == "solved"
    assert main(["predict", *FILE, "--goals", "1", "2", "3", "4", "--out", str(tmp_path / "x.png")]) == 2
    assert main(["predict", *FILE, "--goals", "1", "2", "3", "--goal", "1", "2", "3",
                 "--out", str(tmp_path / "x.png")]) == 2


@pytest.mark.data
def test_evaluate_reaching_with_goal_inference(shared_data, tmp_path) -> None:
    js = tmp_path / "t.json"
    assert main(["evaluate", "--set", "reaching", "--no-ablations", "--goal-inference", "--json", str(js)]) == 0
    gi = json.loads(js.read_text())["goal_inference"]
    assert gi["n"] == 27 and gi["candidates"] == 4 and gi["chance"] == 0.25
    top1, gru = [], []
    for w in gi["per_window"]:
        assert abs(sum(w["probabilities"]) - 1) < 1e-9 and len(w["costs"]) == 4
        cand = np.array(w["candidates"])
        assert np.allclose(cand[:, 2], cand[0, 2])  # the distractors keep the true goal's height
        ok = [k for k, st in enumerate(w["statuses"]) if st not in ("goal_unreachable", "solver_failed")]
        top1.append(min(ok, key=lambda k: w["costs"][k]) == 0)  # the cheapest plausible goal is the true one
        gru.append(int(np.argmin(np.linalg.norm(cand - np.array(w["gru_hand"]), axis=1))) == 0)
    assert gi["top1"] == pytest.approx(np.mean(top1)) and gi["gru_nearest"]["top1"] == pytest.approx(np.mean(gru))
    assert gi["top1"] > gi["gru_nearest"]["top1"]  # the goal-conditioned costs beat the GRU-only baseline

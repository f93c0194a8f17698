"""What ``trajopt-nlp predict`` writes besides the plot: a BVH of the prediction, and never over an input.

Oracles: the BVH reader (:func:`read_bvh`, which parses what :func:`write_bvh` wrote) and the numpy
skeleton FK (``semantic_positions``), against the key joints in the prediction's own JSON.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from trajopt_nlp.cli import EXIT_USAGE, main
from trajopt_nlp.data.bvh import read_bvh
from trajopt_nlp.demo import DEMO_AMC, DEMO_ASF
from trajopt_nlp.kinematics.skeleton_fk import semantic_positions

STEPS = 24  # 1 s at the model's 24 Hz


@pytest.fixture(scope="module")
def user_clip(tmp_path_factory) -> Path:
    """A user's AMC + ASF in their own folder (the shipped demo excerpt)."""
    d = tmp_path_factory.mktemp("mocap")
    shutil.copy(DEMO_ASF, d / DEMO_ASF.name)
    return Path(shutil.copy(DEMO_AMC, d / DEMO_AMC.name))


def test_predict_writes_a_bvh_of_the_observed_and_predicted_frames(user_clip: Path, tmp_path: Path) -> None:
    bvh, js = tmp_path / "out" / "pred.bvh", tmp_path / "pred.json"
    assert main(["predict", str(user_clip), "--out", str(tmp_path / "p.png"), "--json", str(js), "--bvh",
                 str(bvh)]) == 0
    back = read_bvh(bvh)
    result = json.loads(js.read_text())
    assert back.fps == pytest.approx(24.0)
    n_obs = len(back.states) - STEPS
    assert n_obs >= 2
    # the BVH's last STEPS frames are the prediction: its wrist, by the numpy FK of the file read back, is the
    # JSON's wrist (the BVH stores cm with 6 decimals and Euler angles)
    wrist = semantic_positions(back.skeleton, back.states[n_obs:], ["right_wrist"])[:, 0]
    np.testing.assert_allclose(wrist, np.asarray(result["key_joints"]["right_wrist"]), atol=1e-3)
    assert np.linalg.norm(wrist[-1] - np.asarray(result["goal"])) < 0.01


@pytest.mark.parametrize("flag", ["--out", "--json", "--bvh", "--gif"])
def test_predict_never_writes_over_an_input_file(user_clip: Path, flag: str, capsys) -> None:
    for target in (user_clip, user_clip.with_name(DEMO_ASF.name)):
        before = target.read_bytes()
        args = ["predict", str(user_clip), flag, str(target)]
        if flag != "--out":
            args += ["--out", str(user_clip.parent / "plot.png")]
        try:
            rc = main(args)
        except SystemExit as e:  # argparse: an image, GIF or BVH output named like the input (.amc, .asf)
            rc = e.code
        assert rc == EXIT_USAGE
        err = capsys.readouterr().err
        assert "is an input file" in err or ("give a file name ending in" in err and flag != "--json"), err
        assert target.read_bytes() == before


def test_predict_refuses_the_default_inputs_hard_links_and_one_path_for_two_outputs(user_clip: Path, tmp_path: Path,
                                                                                     capsys) -> None:
    """The shipped demo and model (read when no file or --model is given) and a hard link to the motion file are
    inputs too; two outputs on one path would lose one of them."""
    import os

    from trajopt_nlp.checkpoint import default_model_path

    link = tmp_path / "link.amc"
    os.link(user_clip, link)
    before = user_clip.read_bytes()
    cases = [(["predict", "--json", str(DEMO_ASF)], "is an input file"),
             (["predict", "--json", str(DEMO_AMC)], "is an input file"),
             (["predict", "--json", str(default_model_path())], "is an input file"),
             (["predict", str(user_clip), "--json", str(link)], "is an input file"),
             (["predict", str(user_clip), "--out", str(tmp_path / "a.png"), "--json", str(tmp_path / "a.png")],
              "two outputs")]
    for args, message in cases:
        assert main(args) == EXIT_USAGE, args
        assert message in capsys.readouterr().err, args
    assert user_clip.read_bytes() == before and not (tmp_path / "a.png").exists()


def test_predict_writes_its_default_png_only_when_nothing_is_asked_and_never_over_a_file(
        user_clip: Path, tmp_path: Path, monkeypatch) -> None:
    """Found by a new user: every predict wrote ./prediction.png, replacing theirs. Now the default PNG is written
    only when no output is named, and beside an existing one (prediction-1.png, ...)."""
    monkeypatch.chdir(tmp_path)
    mine = tmp_path / "prediction.png"
    mine.write_bytes(b"my own picture")
    assert main(["predict", str(user_clip), "--json", "p.json"]) == 0  # an output named: no PNG
    assert not (tmp_path / "prediction-1.png").exists() and (tmp_path / "p.json").exists()
    assert main(["predict", str(user_clip)]) == 0
    assert main(["predict", str(user_clip)]) == 0
    assert mine.read_bytes() == b"my own picture"
    for name in ("prediction-1.png", "prediction-2.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_output_without_its_suffix_is_refused_before_any_work(user_clip: Path, tmp_path: Path, capsys) -> None:
    """matplotlib would write ``x`` as ``x.png`` elsewhere, and an unknown suffix fail after the solve."""
    for flag, name in (("--out", "x"), ("--out", "x.x"), ("--gif", "x.png"), ("--bvh", "x.txt")):
        with pytest.raises(SystemExit) as e:
            main(["predict", str(user_clip), flag, str(tmp_path / name)])
        assert e.value.code == EXIT_USAGE
        assert "give a file name ending in" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_a_clip_too_short_for_the_model_rate_and_a_nan_start_are_clear_errors(user_clip: Path, tmp_path: Path,
                                                                            capsys) -> None:
    text = user_clip.read_text(encoding="latin-1").splitlines()
    frame_lines = [i for i, ln in enumerate(text) if ln.strip().isdigit()]
    short = tmp_path / "short.amc"
    short.write_text("\n".join(text[:frame_lines[3]]) + "\n", encoding="latin-1")  # 3 frames at 120 Hz
    shutil.copy(user_clip.with_name(DEMO_ASF.name), tmp_path / DEMO_ASF.name)
    assert main(["predict", str(short), "--json", str(tmp_path / "p.json")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "3 frames" in err and "at least 2 observed frames" in err and "Traceback" not in err
    assert main(["predict", str(user_clip), "--start", "nan", "--json", str(tmp_path / "p.json")]) == EXIT_USAGE
    assert "--start must be a time" in capsys.readouterr().err


def test_file_fps_sets_the_rate_of_an_amc(user_clip: Path, tmp_path: Path, capsys) -> None:
    assert main(["predict", str(user_clip), "--file-fps", "60", "--json", str(tmp_path / "p.json")]) in (0, 1)
    assert "resampled from the file's 60 Hz" in capsys.readouterr().out


def test_evaluate_refuses_the_shipped_models_own_training_files(user_clip: Path, tmp_path: Path, capsys) -> None:
    """The shipped checkpoint lists its clips by file name only (it predates full paths): matched by name."""
    d = tmp_path / "data"
    d.mkdir()
    shutil.copy(user_clip.with_name(DEMO_ASF.name), d / DEMO_ASF.name)
    shutil.copy(user_clip, d / "HDM_dg_grabHighR_012_120.amc")  # a training clip of the shipped model, by name
    assert main(["evaluate", "--set", "all", "--data", str(d), "--test-files", "*.amc"]) == EXIT_USAGE
    assert "also training or validation files" in capsys.readouterr().err


def test_predict_help_states_the_defaults_it_uses(capsys) -> None:
    """The numbers in --help are the code's: λ, τ, the default solver, every solver's name."""
    import re

    from trajopt_nlp.goal_inference import DEFAULT_TAU
    from trajopt_nlp.predictor import ALL_SOLVERS, DEFAULT_LAMBDA, DEFAULT_SOLVER
    from trajopt_nlp.terms import LIMIT_SLACK

    with pytest.raises(SystemExit):
        main(["predict", "--help"])
    text = "".join(capsys.readouterr().out.split())  # argparse wraps lines at spaces and hyphens
    assert float(re.search(r"default:thepredictor's,(\S+?)\)", text)[1]) == DEFAULT_LAMBDA
    assert float(re.search(r"exp\(-V/τ\)\(default:([0-9.]+),", text)[1]) == pytest.approx(DEFAULT_TAU, rel=1e-3)
    assert f"(default:{DEFAULT_SOLVER};" in text and all(s in text for s in ALL_SOLVERS)
    assert f"widenedby{100 * LIMIT_SLACK:g}%ofitswidth" in text

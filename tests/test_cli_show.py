"""``trajopt-nlp show``: writes a real picture; bad input ends in one line on stderr and exit status 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _data import require_data
from matplotlib.image import imread

from trajopt_nlp.cli import COMMANDS, build_parser, main
from trajopt_nlp.data.asf_amc import read_amc
from trajopt_nlp.plotting import GROUP_COLOURS, bone_groups

GRAB = "hdm05/mm/HDM_mm_grabHighR_017_120.amc"


def _assert_picture(png: Path, n_panels: int) -> np.ndarray:
    assert png.is_file() and png.stat().st_size > 20_000
    img = imread(png)[..., :3]
    assert img.shape[1] > 300 * n_panels and img.shape[0] > 300
    assert img.std() > 0.05  # not blank
    return img


def _has_colour(img: np.ndarray, hex_colour: str, min_pixels: int = 50) -> bool:
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)]) / 255.0
    return int((np.abs(img - rgb).max(axis=-1) < 0.06).sum()) >= min_pixels


def test_show_amc(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    amc = require_data(GRAB)
    out = tmp_path / "sub" / "grab.png"
    assert main(["show", str(amc), "--out", str(out), "--frames", "0,60,120"]) == 0
    img = _assert_picture(out, 3)
    assert _has_colour(img, GROUP_COLOURS["right arm"]) and _has_colour(img, GROUP_COLOURS["left arm"])
    text = capsys.readouterr().out
    assert "wrote" in text
    # it prints the key joints of the shown frames (where a goal can start from): Pinocchio's world positions
    import re

    from trajopt_nlp.data import load_motion
    from trajopt_nlp.kinematics import world_positions

    line = next(ln for ln in text.splitlines() if ln.strip().startswith("frame 60 "))
    got = [float(v) for v in re.search(r"right_wrist \[([^\]]+)\]", line)[1].split(",")]
    m = load_motion(amc)
    np.testing.assert_allclose(got, world_positions(m.skeleton, m.states[60:61], ["right_wrist"])[0, 0], atol=6e-4)
    # explicit ASF and default frames
    out2 = tmp_path / "grab_default.png"
    assert main(["show", str(amc), "--asf", str(amc.parent / "HDM_mm.asf"), "--out", str(out2)]) == 0
    _assert_picture(out2, 4)


def test_show_bvh(tmp_path: Path) -> None:
    bvh = require_data("cmu/131_01.bvh")
    out = tmp_path / "walk.png"
    assert main(["show", str(bvh), "--out", str(out), "--frames", "0,-1", "--units", "cmu"]) == 0
    _assert_picture(out, 2)


def test_arm_colours_cover_both_naming_schemes() -> None:
    sk = read_amc(require_data(GRAB)).skeleton
    g = bone_groups(sk)
    assert {n for n, v in g.items() if v == "right arm"} == {
        "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb"}
    assert g["lhumerus"] == "left arm" and g["rfemur"] == "right leg" and g["lowerback"] == "trunk"


@pytest.mark.parametrize("make, args", [
    (lambda d: d / "missing.amc", []),
    (lambda d: d / "missing.bvh", []),
    (lambda d: (d / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n") and d / "bad.bvh", []),
    (lambda d: (d / "clip.c3d").write_text("x") and d / "clip.c3d", []),
    (lambda d: require_data(GRAB), ["--frames", "0,5000"]),
    (lambda d: require_data(GRAB), ["--asf", "/nonexistent/x.asf"]),
])
def test_show_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture, make, args: list[str]) -> None:
    path = make(tmp_path)
    out = tmp_path / "x.png"
    assert main(["show", str(path), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("trajopt-nlp show: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert not out.exists()


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as e:
        main(["show", "x.amc"])  # --out missing
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["show", "x.amc", "--out", "x.png", "--frames", "a,b"])
    assert e.value.code == 2
    assert main([]) == 2
    assert "show" in capsys.readouterr().err
    assert [c.name for c in COMMANDS][0] == "show" and "show" in build_parser().format_help()


def test_python_dash_m(tmp_path: Path) -> None:
    """``python -m trajopt_nlp`` runs the same CLI (a subprocess: exit status and stderr for real)."""
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\n")
    r = subprocess.run([sys.executable, "-m", "trajopt_nlp", "show", str(bad), "--out", str(tmp_path / "x.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and str(bad) in r.stderr and "Traceback" not in r.stderr


def test_predict_main_job_runs_on_the_shipped_model(tmp_path, capsys) -> None:
    """The README's main-job command: no data needed, a PNG and a solved reach."""
    import json

    from trajopt_nlp.cli import main

    out, js = tmp_path / "p.png", tmp_path / "p.json"
    assert main(["predict", "--out", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "status: solved" in text and "demo clip" in text
    assert out.stat().st_size > 20000
    res = json.loads(js.read_text())
    assert res["status"] == "solved" and res["goal_error_m"] <= 0.01
    assert len(res["states"]) == 24 and set(res["key_joints"]) >= {"right_wrist", "base"}

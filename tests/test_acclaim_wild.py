"""ASF/AMC as written in the wild: CMU file names, frame rates and angle units in the AMC's own header,
frame numbers that do not start at 1, comments and documentation lines, ``(-inf inf)`` limits.

The source is a train-actor HDM05 clip (bd). Each variant is the same motion rewritten as another
exporter writes it; the oracle is the original file read as it is, compared joint by joint in world
metres by the numpy FK.
"""

from __future__ import annotations

import logging
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from _data import require_data

from trajopt_nlp.data import MotionFileError, load_motion
from trajopt_nlp.data.asf_amc import DEFAULT_AMC_FPS, read_amc, read_asf
from trajopt_nlp.kinematics.skeleton_fk import skeleton_fk
from trajopt_nlp.terms import JointLimits

pytestmark = pytest.mark.data

CLIP = "hdm05/bd/HDM_bd_grabHighR_001_120.amc"
N_FRAMES = 60  # a half second is enough for every check


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> tuple[Path, list[str], list[str]]:
    """(folder, ASF lines, AMC lines of the first N_FRAMES frames) of the clip, copied under a CMU-style name."""
    d = tmp_path_factory.mktemp("acclaim")
    amc = require_data(CLIP)
    asf = read_asf_path = amc.parent / "HDM_bd.asf"
    shutil.copy(read_asf_path, d / "07.asf")
    asf_lines = asf.read_text(encoding="latin-1").splitlines()
    amc_lines = amc.read_text(encoding="latin-1").splitlines()
    first_frames = [i for i, ln in enumerate(amc_lines) if ln.strip().isdigit()]
    return d, asf_lines, amc_lines[:first_frames[N_FRAMES]]


def _positions(motion) -> np.ndarray:
    pos, _ = skeleton_fk(motion.skeleton, motion.states)
    return np.stack([pos[b.name] for b in motion.skeleton.bones], axis=1)


@pytest.fixture(scope="module")
def original(source):
    d, _, amc_lines = source
    (d / "orig.amc").write_text("\n".join(amc_lines) + "\n", encoding="latin-1")
    return read_amc(d / "orig.amc", asf=d / "07.asf", fps=120.0)


def _write(d: Path, name: str, lines: list[str]) -> Path:
    path = d / name
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


def test_a_cmu_trial_number_is_not_a_frame_rate(source, original, caplog) -> None:
    """CMU's ``SS_TT.amc`` is subject SS, trial TT: read at 120 Hz with a warning, not at TT Hz; an HDM05 name's
    ``_120`` and an explicit rate still decide."""
    d, _, amc_lines = source
    path = _write(d, "07_12.amc", amc_lines)
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.asf_amc"):
        m = read_amc(path, asf=d / "07.asf")
    assert m.fps == DEFAULT_AMC_FPS == 120.0
    assert "does not carry its frame rate" in caplog.text
    assert read_amc(path, asf=d / "07.asf", fps=60.0).fps == 60.0
    hdm = _write(d, "HDM_bd_grabHighR_001_60.amc", amc_lines)
    assert read_amc(hdm, asf=d / "07.asf").fps == 60.0
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.asf_amc"):
        assert read_amc(hdm, asf=d / "07.asf", fps=120.0).fps == 120.0
    assert "not the 60 Hz its name says" in caplog.text
    with pytest.raises(ValueError, match="positive"):
        read_amc(path, asf=d / "07.asf", fps=float("nan"))


def test_samples_per_second_header_sets_the_rate(source, original, caplog) -> None:
    d, _, amc_lines = source
    path = _write(d, "take.amc", [amc_lines[0], ":SAMPLES-PER-SECOND 60", *amc_lines[1:]])
    m = read_amc(path, asf=d / "07.asf")
    assert m.fps == 60.0
    np.testing.assert_array_equal(m.states, original.states)  # the same frames, another clock
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.asf_amc"):
        assert read_amc(path, asf=d / "07.asf", fps=30.0).fps == 30.0
    assert "not the 60 Hz its :SAMPLES-PER-SECOND line says" in caplog.text
    bad = _write(d, "bad_rate.amc", [":SAMPLES-PER-SECOND 0", *amc_lines[1:]])
    with pytest.raises(MotionFileError, match="samples per second") as e:
        read_amc(bad, asf=d / "07.asf")
    assert e.value.line == 1


def test_the_amc_angle_line_wins_over_the_asf_unit(source, original, caplog) -> None:
    """An AMC that says ``:RADIANS`` holds radians whatever the ASF's ``angle``: the same poses."""
    d, asf_lines, amc_lines = source
    out = []
    for ln in amc_lines:
        toks = ln.split()
        if ln.strip() == ":DEGREES":
            out.append(":RADIANS")
        elif toks and not toks[0].isdigit() and toks[0][0] not in "#:":
            root = toks[0] == "root"  # its first three values are translations
            vals = [float(t) if root and i < 3 else np.deg2rad(float(t)) for i, t in enumerate(toks[1:])]
            out.append(" ".join([toks[0], *(f"{v:.12g}" for v in vals)]))
        else:
            out.append(ln)
    path = _write(d, "radians.amc", out)
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.asf_amc"):
        m = read_amc(path, asf=d / "07.asf", fps=120.0)
    assert "angles read in radians" in caplog.text
    assert np.abs(_positions(m) - _positions(original)).max() < 1e-6


@pytest.mark.parametrize("first", [0, 101])
def test_frame_numbers_may_start_anywhere_then_count_up(source, original, first: int) -> None:
    d, _, amc_lines = source
    out, k = [], first
    for ln in amc_lines:
        if ln.strip().isdigit():
            out.append(str(k))
            k += 1
        else:
            out.append(ln)
    m = read_amc(_write(d, f"from{first}.amc", out), asf=d / "07.asf", fps=120.0)
    np.testing.assert_array_equal(m.states, original.states)
    # a skipped number is still an error, with its line (the careful parser, zero-padded numbers)
    skipped = [f"{int(ln):04d}" if ln.strip().isdigit() else ln for ln in out]
    third = next(i for i, ln in enumerate(skipped) if ln == f"{first + 2:04d}")
    skipped[third] = f"{first + 3:04d}"
    with pytest.raises(MotionFileError, match=f"expected {first + 2}") as e:
        read_amc(_write(d, f"skip{first}.amc", skipped), asf=d / "07.asf", fps=120.0)
    assert e.value.line == third + 1


def test_asf_comments_documentation_and_unbounded_limits(source, original) -> None:
    """Trailing ``#`` comments, documentation lines that start with ``:``, and ``(-inf inf)`` limits (no limit
    on that DOF) read as the original skeleton."""
    d, asf_lines, amc_lines = source
    out: list[str] = []
    for ln in asf_lines:
        if ln.strip().lower() == ":documentation":
            out += [ln, ":exported by a tool that writes colons"]
        elif ln.strip().startswith("limits (-10.0 170.0)") and not any("-inf inf" in x for x in out):
            out.append(ln.replace("(-10.0 170.0)", "(-inf inf)") + "   # no limit here")  # a 1-DOF knee
        elif ln.strip().startswith("length"):
            out.append(ln + "  # cm in the studio")
        else:
            out.append(ln)
    assert sum("-inf inf" in ln for ln in out) == 1
    asf = _write(d, "wild.asf", out)
    sk = read_asf(asf).skeleton
    m = read_amc(d / "orig.amc", asf=asf, fps=120.0)
    np.testing.assert_array_equal(_positions(m), _positions(original))
    unlimited = [b for b, o in zip(sk.bones, original.skeleton.bones, strict=True) if b.limits != o.limits]
    assert len(unlimited) == 1
    b, o = unlimited[0], next(x for x in original.skeleton.bones if x.name == unlimited[0].name)
    assert set(o.limits) - set(b.limits) == {b.dofs[0]}  # that DOF has no limit; the others keep theirs
    assert JointLimits.of(sk).lower.size == JointLimits.of(original.skeleton).lower.size - 1
    half = [re.sub(r"\(-inf inf\)", "(-inf 170.0)", ln) for ln in out]
    lim = JointLimits.of(read_asf(_write(d, "half.asf", half)).skeleton)
    assert np.isfinite(lim.lower).all() and lim.lower.min() <= -100.0  # one open side: far from any angle
    for bad, match in (("(nan 170.0)", "NaN limits"), ("(180.0 170.0)", "lower limit above")):
        text = [re.sub(r"\(-inf inf\)", bad, ln) for ln in out]
        with pytest.raises(MotionFileError, match=match):
            read_asf(_write(d, "bad_limits.asf", text))


def test_file_fps_reaches_every_reader(source, original, tmp_path) -> None:
    """``load_motion(fps=)`` sets an AMC's rate and replaces a BVH's Frame Time (with a warning)."""
    from trajopt_nlp.data.bvh import write_bvh

    d, _, _ = source
    assert load_motion(d / "orig.amc", asf=d / "07.asf", fps=100.0).fps == 100.0
    bvh = write_bvh(tmp_path / "clip.bvh", original)
    assert load_motion(bvh).fps == pytest.approx(120.0)
    assert load_motion(bvh, fps=60.0).fps == 60.0


def test_marker_and_scene_formats_get_a_way_forward(tmp_path) -> None:
    """A .c3d (marker positions) or .fbx is not read; the error says what to export instead."""
    for ext in (".c3d", ".trc", ".fbx"):
        path = tmp_path / f"take{ext}"
        path.write_bytes(b"\0" * 16)
        with pytest.raises(ValueError, match="supported: .amc with .asf, .bvh.*export BVH"):
            load_motion(path)
    (tmp_path / "take.xyz").write_bytes(b"\0")
    with pytest.raises(ValueError, match=r"supported: \.amc with \.asf, \.bvh, \.hdf5 as humoro/MoGaze writes it\)$"):
        load_motion(tmp_path / "take.xyz")

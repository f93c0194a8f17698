"""Fuzzed mocap readers: any byte string gives a :class:`Motion` or a :class:`MotionFileError`.

The contract (see :mod:`trajopt_nlp.data.errors`): a reader returns a ``Motion`` whose states are
finite, ``[N >= 1, layout.dim]``, at a finite positive rate, or raises ``MotionFileError`` naming the
file it read and ``line``: an ``int`` in ``1 .. number of lines`` (lines as an editor numbers them:
``\\n``, ``\\r\\n`` and ``\\r`` end a line), or ``None`` only for an error of the whole file (empty
file, no frames, a missing section). Anything else (IndexError, UnicodeDecodeError, RecursionError,
a numpy overflow warning, MemoryError from a huge declared count, ...) fails the test. The one other
documented outcome is ``read_bvh(units="auto")``'s ``ValueError`` when the rest pose fits no unit.

Inputs: arbitrary bytes, token soups of the formats' keywords and nasty numbers, and structured
mutations (delete / duplicate / swap / replace lines and tokens, truncate, change line endings) of
small valid files, synthetic and real (HDM05 ``bd``, CMU 131), since random bytes rarely get past a
header. The AMC fast parser is checked against the careful one on every mutated file (same states or
the same error). ``derandomize=True`` keeps CI reproducible; 600 examples per test keep the file ~15 s on 2 cores.
"""

from __future__ import annotations

import itertools
import os
import re
import warnings
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from _data import require_data
from hypothesis import HealthCheck, currently_in_test_context, event, given, settings
from hypothesis import strategies as st

from trajopt_nlp.data import Motion, MotionFileError, asf_amc, load_motion
from trajopt_nlp.data.asf_amc import read_amc, read_asf
from trajopt_nlp.data.bvh import read_bvh

#: ``FUZZ_EXAMPLES=20000 pytest tests/test_fuzz_parsers.py`` fuzzes longer, with fresh random examples.
_LONG = int(os.environ.get("FUZZ_EXAMPLES", "0"))
FUZZ = settings(max_examples=_LONG or 600, deadline=None, derandomize=not _LONG, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ----------------------------------------------------------------------------- seeds

ASF = b"""\
# tiny skeleton
:version 1.10
:name tiny
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name hip
     direction 0 -1 0
     length 7
     axis 0 0 20 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name shin
     direction 0 -1 0.1
     length 7
     axis 0 0 0 XYZ
    dof rx
    limits (-10.0 170.0)
  end
  begin
     id 3
     name spine
     direction 0 1 0
     length 8
     axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root hip spine
    hip shin
  end
"""

AMC = b"""\
# tiny motion
:FULLY-SPECIFIED
:DEGREES
1
root 1.0 17.0 -2.0 -10.0 168.3 5.0
hip 10.0 -20.0 30.0
shin 45.0
2
root 1.1 17.1 -2.1 -11.0 169.0 6.0
hip 11.0 -21.0 31.0
shin 46.0
3
root 1.2 17.2 -2.2 -12.0 170.0 7.0
hip 12.0 -22.0 32.0
shin 47.0
"""

BVH = b"""\
HIERARCHY
ROOT Hips
{
  OFFSET 0.0 90.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Knee
  {
    OFFSET 10.0 -40.0 2.0
    CHANNELS 2 Xrotation Zrotation
    End Site
    {
      OFFSET 0.0 -45.0 3.0
    }
  }
  JOINT Chest
  {
    OFFSET 0.0 20.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 55.0 0.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333
1.0 2.0 3.0 10 20 30 40 50 1 2 3
1.5 2.5 3.5 12 22 32 42 52 2 3 4
2.0 3.0 4.0 14 24 34 44 54 3 4 5
"""


def _bvh_head(path: Path, n_frames: int = 4) -> bytes:
    """A real BVH cut to its hierarchy and first ``n_frames`` frames, with ``Frames:`` fixed."""
    lines = path.read_bytes().splitlines(keepends=True)
    at = next(i for i, ln in enumerate(lines) if ln.strip() == b"MOTION")
    return b"".join(lines[:at + 1] + [b"Frames: %d\n" % n_frames] + lines[at + 2:at + 3 + n_frames])


def _amc_head(path: Path, n_frames: int = 3) -> bytes:
    """A real AMC cut after its first ``n_frames`` frames."""
    lines = path.read_bytes().splitlines(keepends=True)
    starts = [i for i, ln in enumerate(lines) if ln.strip().isdigit()]
    return b"".join(lines[:starts[n_frames]])


@pytest.fixture(scope="module", params=["synthetic", "cmu"])
def bvh_seed(request) -> bytes:
    if request.param == "synthetic":
        return BVH
    return _bvh_head(require_data("cmu/131_01.bvh"))


@pytest.fixture(scope="module", params=["synthetic", "hdm05"])
def amc_seed(request) -> tuple[bytes, bytes]:
    if request.param == "synthetic":
        return ASF, AMC
    d = require_data("hdm05/bd")
    return (d / "HDM_bd.asf").read_bytes(), _amc_head(d / "HDM_bd_depositFloorR_001_120.amc")


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


_names = itertools.count()


def _write(folder: Path, suffix: str, data: bytes) -> Path:
    """A fresh file per example (no reader cache can serve a previous example's content)."""
    p = folder / f"f{next(_names)}{suffix}"
    p.write_bytes(data)
    return p


# ----------------------------------------------------------------------------- the property


def line_count(data: bytes) -> int:
    """Lines as an editor numbers them: ``\\n``, ``\\r\\n`` and ``\\r`` end a line (independent oracle)."""
    text = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    return text.count(b"\n") + (1 if text and not text.endswith(b"\n") else 0)


def check_error(err: MotionFileError, files: dict[Path, bytes]) -> None:
    """``err`` names one of the files read and a line inside it (or ``None``, a whole-file error)."""
    by_path = {str(p): data for p, data in files.items()}
    assert err.path in by_path, (err.path, list(by_path))
    assert str(err).startswith(err.path) and len(str(err)) > len(err.path) + 2
    if err.line is not None:
        n = line_count(by_path[err.path])
        assert type(err.line) is int and 1 <= err.line <= n, (err.line, n, str(err))
        assert str(err).startswith(f"{err.path}:{err.line}: ")


def check_motion(m: Motion) -> None:
    assert isinstance(m, Motion)
    assert m.states.ndim == 2 and m.states.shape[0] >= 1 and m.states.shape[1] == m.layout.dim
    assert np.isfinite(m.states).all()
    assert np.isfinite(m.fps) and m.fps > 0


def outcome(read, files: dict[Path, bytes], allow_value_error: str | None = None) -> Motion | MotionFileError:
    """Run ``read()`` with warnings as errors; a Motion or a checked MotionFileError, else fail."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            m = read()
        except MotionFileError as e:
            check_error(e, files)
            if currently_in_test_context():  # statistics of the property tests
                event("MotionFileError " + ("(whole file)" if e.line is None else "(line)"))
            return e
        except ValueError as e:
            if allow_value_error is None or type(e) is not ValueError or allow_value_error not in str(e):
                raise
            return e
    check_motion(m)
    if currently_in_test_context():
        event("Motion")
    return m


def expect_error(read, files: dict[Path, bytes], match: str) -> MotionFileError:
    """``read()`` raises a checked MotionFileError (warnings as errors) whose message has ``match``."""
    got = outcome(read, files)
    assert isinstance(got, MotionFileError), f"loaded instead of raising: {got}"
    assert re.search(match, str(got)), (match, str(got))
    return got


def check_bvh(folder: Path, data: bytes) -> None:
    p = _write(folder, ".bvh", data)
    files = {p: data}
    explicit = outcome(lambda: read_bvh(p, units="cm"), files)
    auto = outcome(lambda: load_motion(p), files, allow_value_error="cannot tell the length unit")
    if isinstance(explicit, MotionFileError):  # the file is bad whatever the units
        assert isinstance(auto, MotionFileError) and str(auto) == str(explicit)


def check_amc(folder: Path, asf: bytes, amc: bytes) -> None:
    pa = _write(folder, ".asf", asf)
    pm = _write(folder, "_120.amc", amc)
    files = {pa: asf, pm: amc}
    got = outcome(lambda: read_amc(pm, asf=pa), files)
    with mock.patch.object(asf_amc, "_parse_amc_fast", lambda *a: None):
        careful = outcome(lambda: read_amc(pm, asf=pa), files)
    # the fast path only changes speed: same states, or the careful parser's error
    if isinstance(got, Motion):
        assert isinstance(careful, Motion)
        np.testing.assert_array_equal(got.states, careful.states)
    else:
        assert isinstance(careful, MotionFileError) and str(careful) == str(got)


# ----------------------------------------------------------------------------- strategies

NASTY_NUMBERS = ["nan", "-nan", "inf", "-Infinity", "1e999", "-1e400", "1e308", "-1.7976931348623157e308",
                 "4.9e-324", "1e-320", "0", "-0", "0.0", "-1", "-5", "1_0", "0x10", "1e", ".", "-", "+.5e-3",
                 "99999999999999999999", "9" * 5000, "\xb2", "\xb9\xb3", "1,5", "١"]
NEWLINES = ["\n", "\r\n", "\r", "\n\r", "\x0c", "\x0b", "\x85", "\x1c", "\x00", "\u2028"]


def _soup(keywords: list[str]) -> st.SearchStrategy[bytes]:
    token = st.one_of(st.sampled_from(keywords), st.sampled_from(NASTY_NUMBERS),
                      st.integers(-10**6, 10**6).map(str), st.floats(allow_nan=True).map(repr),
                      st.text(max_size=6))
    sep = st.sampled_from([" ", "\t", "  ", *NEWLINES])
    return st.lists(st.tuples(token, sep), max_size=120).map(
        lambda ts: "".join(t + s for t, s in ts).encode("utf-8", "surrogatepass"))


BVH_WORDS = ["HIERARCHY", "ROOT", "JOINT", "End", "Site", "{", "}", "OFFSET", "CHANNELS", "MOTION", "Frames:",
             "Frame", "Time:", "Frame Time:", "3", "6", "Xposition", "Yposition", "Zposition", "Xrotation",
             "Yrotation", "Zrotation", "Wrotation", "Hips", "base.rotation"]
ASF_WORDS = [":version", ":name", ":units", ":root", ":bonedata", ":hierarchy", "begin", "end", "name", "id",
             "direction", "length", "axis", "dof", "limits", "order", "orientation", "angle", "deg", "rad",
             "TX", "TY", "TZ", "RX", "RY", "RZ", "rx", "ry", "rz", "XYZ", "ZYX", "root", "hip", "shin", "spine",
             "(", ")", "(-10 10)", "mass"]
AMC_WORDS = [":FULLY-SPECIFIED", ":DEGREES", "#", "1", "2", "3", "root", "hip", "shin", "spine", "lfemur"]


@st.composite
def mutated(draw, seed: bytes, words: list[str]) -> bytes:
    """``seed`` with a few line / token / byte level damages."""
    lines = seed.split(b"\n")
    garbage = st.one_of(st.sampled_from(NASTY_NUMBERS + words), st.text(max_size=8)).map(
        lambda s: s.encode("utf-8", "surrogatepass"))
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            lines = [b""]
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "swap", "replace_token", "insert_token", "delete_token",
                                   "duplicate_token", "garbage_line", "number_garbage", "truncate", "newlines",
                                   "bytes"]))
        toks = lines[i].split(b" ")
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines[i:i] = [lines[i]] * draw(st.integers(1, 3))
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op in ("replace_token", "insert_token", "delete_token", "duplicate_token"):
            k = draw(st.integers(0, len(toks) - 1))
            if op == "replace_token":
                toks[k] = draw(garbage)
            elif op == "insert_token":
                toks.insert(k, draw(garbage))
            elif op == "duplicate_token":
                toks.insert(k, toks[draw(st.integers(0, len(toks) - 1))])
            else:
                del toks[k]
            lines[i] = b" ".join(toks)
        elif op == "garbage_line":
            lines.insert(i, b" ".join(draw(st.lists(garbage, min_size=1, max_size=6))))
        elif op == "number_garbage":  # every number on the line becomes the same bad value
            bad = draw(st.sampled_from(NASTY_NUMBERS)).encode("utf-8")
            lines[i] = re.sub(rb"-?\d+(\.\d*)?(e-?\d+)?", lambda _m, b=bad: b, lines[i])
        elif op == "truncate":
            text = b"\n".join(lines)
            lines = text[:draw(st.integers(0, len(text)))].split(b"\n")
        elif op == "newlines":
            nl = draw(st.sampled_from(NEWLINES)).encode("latin-1", "replace")
            return nl.join(lines)
        else:
            lines[i] = draw(st.binary(max_size=12)) + lines[i][draw(st.integers(0, len(lines[i]))):]
    return b"\n".join(lines)


# ----------------------------------------------------------------------------- property tests


@FUZZ
@given(data=st.one_of(st.binary(max_size=400), _soup(BVH_WORDS)))
def test_bvh_any_bytes(fuzz_dir: Path, data: bytes) -> None:
    check_bvh(fuzz_dir, data)


@FUZZ
@given(data=st.data())
def test_bvh_mutations(fuzz_dir: Path, bvh_seed: bytes, data) -> None:
    check_bvh(fuzz_dir, data.draw(mutated(bvh_seed, BVH_WORDS)))


@FUZZ
@given(asf=st.one_of(st.binary(max_size=400), _soup(ASF_WORDS)), amc=st.one_of(st.binary(max_size=200),
                                                                              _soup(AMC_WORDS)))
def test_asf_amc_any_bytes(fuzz_dir: Path, asf: bytes, amc: bytes) -> None:
    check_amc(fuzz_dir, asf, amc)
    check_amc(fuzz_dir, ASF, amc)


@FUZZ
@given(data=st.data(), which=st.sampled_from(["asf", "amc", "both"]))
def test_asf_amc_mutations(fuzz_dir: Path, amc_seed: tuple[bytes, bytes], data, which: str) -> None:
    asf, amc = amc_seed
    if which in ("asf", "both"):
        asf = data.draw(mutated(asf, ASF_WORDS))
    if which in ("amc", "both"):
        amc = data.draw(mutated(amc, AMC_WORDS))
    check_amc(fuzz_dir, asf, amc)


def test_seeds_are_valid(fuzz_dir: Path, bvh_seed: bytes, amc_seed: tuple[bytes, bytes]) -> None:
    """The mutation seeds themselves load (else the mutations would test error paths only)."""
    p = _write(fuzz_dir, ".bvh", bvh_seed)
    assert len(read_bvh(p)) == int(re.search(rb"Frames:\s*(\d+)", bvh_seed).group(1))
    pa, pm = _write(fuzz_dir, ".asf", amc_seed[0]), _write(fuzz_dir, "_120.amc", amc_seed[1])
    assert len(read_amc(pm, asf=pa)) == 3
    assert read_asf(pa).skeleton.bones


# ----------------------------------------------------------------------------- targeted corruptions
# Each must raise at the named line, never load something else (a silent wrong answer).

_BVH_ROW = BVH.split(b"\n").index(b"1.0 2.0 3.0 10 20 30 40 50 1 2 3") + 1  # line of frame 1


@pytest.mark.parametrize("damage, line, match", [
    (lambda t: t.replace(b" 40 50 1 2 3\n1.5", b" 40 50 1 2\n1.5"), _BVH_ROW, "10 values"),  # a value short
    (lambda t: t.replace(b" 42 52 2 3 4", b" 42 52 2 3 4 5"), _BVH_ROW + 1, "12 values"),  # one too many
    (lambda t: t.replace(b"Frames: 3", b"Frames: 4"), None, "truncated"),  # count above the data
    (lambda t: t.replace(b"Frames: 3", b"Frames: 2"), _BVH_ROW + 2, "more frame lines"),  # below it
    (lambda t: t.replace(b"Frames: 3", b"Frames: 99999999999999999"), None, "truncated"),  # allocates nothing
    (lambda t: t.replace(b"Frames: 3", b"Frames: 0"), _BVH_ROW - 2, "Frames"),
    (lambda t: t.replace(b"Frames: 3", b"Frames: -3"), _BVH_ROW - 2, "Frames"),
    (lambda t: t.replace(b"CHANNELS 2", b"CHANNELS 3"), 10, "unknown channel"),  # count above the names
    (lambda t: t.replace(b"CHANNELS 3", b"CHANNELS 2"), 18, "unexpected 'Yrotation'"),  # below them
])
def test_bvh_targeted_corruptions(fuzz_dir: Path, damage, line: int | None, match: str) -> None:
    data = damage(BVH)
    assert data != BVH
    p = _write(fuzz_dir, ".bvh", data)
    with pytest.raises(MotionFileError, match=match) as e:
        read_bvh(p)
    check_error(e.value, {p: data})
    assert e.value.line == (line_count(data) if line is None else line)


def test_real_bvh_short_frame_line(fuzz_dir: Path) -> None:
    """A real file (CMU) whose third frame lost its last value: an error at that line."""
    data = _bvh_head(require_data("cmu/131_01.bvh"))
    lines = data.splitlines()
    at = lines.index(b"MOTION") + 5  # index of frame 3
    lines[at] = lines[at].rstrip().rsplit(b" ", 1)[0]
    p = _write(fuzz_dir, ".bvh", b"\r\n".join(lines))
    with pytest.raises(MotionFileError, match="values") as e:
        read_bvh(p)
    assert e.value.line == at + 1


def _drop_amc_line(amc: bytes, frame: int, bone: bytes) -> tuple[bytes, int]:
    """``amc`` without ``bone``'s line in ``frame``, and the line number of that frame's number."""
    lines = amc.split(b"\n")
    start = lines.index(str(frame).encode())
    k = next(i for i in range(start + 1, len(lines)) if lines[i].split(b" ", 1)[0] == bone)
    return b"\n".join(lines[:k] + lines[k + 1:]), start + 1


@pytest.mark.parametrize("seed", ["synthetic", "hdm05"])
@pytest.mark.parametrize("frame, bone", [(1, b"hip"), (2, b"root"), (3, b"shin")])
def test_amc_frame_missing_a_bone(fuzz_dir: Path, seed: str, frame: int, bone: bytes) -> None:
    """Fast and careful parser alike: a frame without one of its bones names that frame."""
    if seed == "synthetic":
        asf, amc = ASF, AMC
    else:
        d = require_data("hdm05/bd")
        asf, amc = (d / "HDM_bd.asf").read_bytes(), _amc_head(d / "HDM_bd_depositFloorR_001_120.amc")
        bone = {b"hip": b"lfemur", b"shin": b"ltibia"}.get(bone, bone)
    data, line = _drop_amc_line(amc, frame, bone)
    pa, pm = _write(fuzz_dir, ".asf", asf), _write(fuzz_dir, "_120.amc", data)
    with pytest.raises(MotionFileError, match="missing") as e:
        read_amc(pm, asf=pa)
    assert e.value.path == str(pm) and e.value.line == line


def test_amc_missing_and_repeated_bones_do_not_realign(fuzz_dir: Path) -> None:
    """Frame 2 lacks ``shin`` and frame 3 has it twice: same line count, but no frame may borrow a bone."""
    lines = AMC.split(b"\n")
    i2, i3 = lines.index(b"2"), lines.index(b"3")
    lines = lines[:i2 + 3] + lines[i2 + 4:i3 + 3] + [b"shin 46.0"] + lines[i3 + 3:]
    data = b"\n".join(lines)
    assert data.count(b"\n") == AMC.count(b"\n")
    pa, pm = _write(fuzz_dir, ".asf", ASF), _write(fuzz_dir, "_120.amc", data)
    with pytest.raises(MotionFileError, match="missing") as e:
        read_amc(pm, asf=pa)
    assert e.value.line == i2 + 1


# ----------------------------------------------------------------------------- regressions
# One minimal input per defect the fuzzing (or reading the parsers for it) found; the comment
# names what the reader did before the fix.

def _line_of(text: bytes, needle: bytes) -> int:
    """Line number (1-based) of the first ``needle`` in ``text``."""
    return text[:text.index(needle)].count(b"\n") + 1


_DEEP = 1000  # nested joints: beyond Python's recursion limit for a recursive-descent parser
_BVH_REGRESSIONS = {  # name: (file, the text the error must point at (None: no line), message)
    # empty file: MotionFileError with line 0, then "no MOTION section" (not what is wrong)
    "empty": (b"", None, "empty file"),
    "only white space": (b" \r\n\t\n", None, "empty file"),
    # a UTF-8 BOM (Windows tools): "expected HIERARCHY at the start of the file"; line numbers unchanged
    "bom": (b"\xef\xbb\xbf" + BVH.replace(b"Frames: 3", b"Frames: x"), b"Frames:", "Frames"),
    # a form feed split the line for the reader, not for an editor: reported line 5 for line 4
    "form feed": (b"HIERARCHY \x0c\nROOT A\n{\nOFFSET 0 0 x\n}\nMOTION\n", b"OFFSET 0 0 x", "expected a number"),
    # cp1252 ellipsis (\x85) in a header: same line shift
    "nel": (BVH.replace(b"ROOT Hips", b"ROOT Hips\x85").replace(b"CHANNELS 6", b"CHANNELS 7"), b"  CHANNELS 7",
            "expected a count"),
    # '\xb2'.isdigit() is True but int() rejects it: ValueError
    "superscript count": (b"HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS \xb2 Xrotation Yrotation\n}\nMOTION\n"
                          b"Frames: 1\nFrame Time: 0.1\n0 0\n", b"CHANNELS", "expected a count"),
    "superscript frames": (BVH.replace(b"Frames: 3", b"Frames: \xb3"), b"Frames:", "Frames"),
    # int() of more than 4300 digits: ValueError
    "long count": (BVH.replace(b"CHANNELS 2", b"CHANNELS " + b"9" * 5000), b"CHANNELS 999", "expected a count"),
    "long frames": (BVH.replace(b"Frames: 3", b"Frames: " + b"9" * 5000), b"Frames:", "Frames"),
    # RecursionError
    "deep nesting": (b"HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n"
                     + b"".join(b"JOINT J%d\n{\nOFFSET 0 1 0\n" % i for i in range(_DEEP)) + b"}\n" * (_DEEP + 1)
                     + b"MOTION\nFrames: 1\nFrame Time: 0.1\n0\n", b"JOINT J127\n", "nested more than 128"),
    # 1 / 4.9e-324 is inf: OverflowError in round()
    "frame time": (BVH.replace(b"Frame Time: 0.0083333", b"Frame Time: 4.9e-324"), b"Frame Time", "Frame Time"),
    # loaded as a 1e306 m bone; near the float limit (-1.8e308, found by the fuzzer) the unit
    # conversion overflowed: RuntimeWarning, inf states
    "huge offset": (BVH.replace(b"OFFSET 10.0 -40.0 2.0", b"OFFSET 1e308 -40.0 2.0"), b"    OFFSET 1e308", "beyond"),
    # loaded: the base 1e306 m away
    "huge value": (BVH.replace(b"1.0 2.0 3.0 10", b"1e308 2.0 3.0 10"), b"1e308 2.0", "beyond"),
    # a joint named like a state block: ValueError "duplicate state block"
    "reserved name": (BVH.replace(b"JOINT Chest", b"JOINT base.rotation"), b"  JOINT base", "reserved"),
}


@pytest.mark.parametrize("name", list(_BVH_REGRESSIONS))
def test_bvh_regressions(fuzz_dir: Path, name: str) -> None:
    data, at, match = _BVH_REGRESSIONS[name]
    p = _write(fuzz_dir, ".bvh", data)
    err = expect_error(lambda: read_bvh(p, units="cm"), {p: data}, match)
    assert err.line == (None if at is None else _line_of(data, at))


_BOMS = {"utf-8": b"\xef\xbb\xbf", "utf-16-le": b"\xff\xfe", "utf-16-be": b"\xfe\xff"}


@pytest.mark.parametrize("encoding", list(_BOMS))
def test_byte_order_marks_read_as_without(fuzz_dir: Path, encoding: str) -> None:
    """BVH, ASF and AMC files with a byte-order mark (as Windows editors write them) load exactly like
    the plain files; the mark was read as Latin-1 text (``ï»¿HIERARCHY``) and the file refused."""
    def marked(data: bytes) -> bytes:
        return _BOMS[encoding] + data.decode("latin-1").encode(encoding)

    plain = read_bvh(_write(fuzz_dir, ".bvh", BVH), units="cm")
    got = read_bvh(_write(fuzz_dir, ".bvh", marked(BVH)), units="cm")
    np.testing.assert_array_equal(got.states, plain.states)
    assert got.skeleton.bone_names == plain.skeleton.bone_names
    pa, pm = _write(fuzz_dir, ".asf", ASF), _write(fuzz_dir, "_120.amc", AMC)
    ref = read_amc(pm, asf=pa)
    for asf, amc in ((marked(ASF), AMC), (ASF, marked(AMC))):
        m = read_amc(_write(fuzz_dir, "_120.amc", amc), asf=_write(fuzz_dir, ".asf", asf))
        np.testing.assert_array_equal(m.states, ref.states)
    # the line numbers after a mark are the editor's
    bad = marked(AMC.replace(b"shin 46.0", b"shin 4x6"))
    with pytest.raises(MotionFileError, match="expected numbers") as e:
        read_amc(_write(fuzz_dir, "_120.amc", bad), asf=pa)
    assert e.value.line == _line_of(AMC, b"shin 46.0")


def test_empty_files_and_folders_say_so(fuzz_dir: Path) -> None:
    """An empty ASF/AMC is "empty file" (was ":bonedata not found"); a folder given as the file is "is a
    directory" (was "BVH file not found" / "unsupported motion format ''")."""
    pa, pm = _write(fuzz_dir, ".asf", ASF), _write(fuzz_dir, "_120.amc", AMC)
    with pytest.raises(MotionFileError, match="empty file"):
        read_amc(pm, asf=_write(fuzz_dir, ".asf", b""))
    with pytest.raises(MotionFileError, match="empty file"):
        read_amc(_write(fuzz_dir, "_120.amc", b"\n\n"), asf=pa)
    folder = fuzz_dir / "takes.bvh"
    folder.mkdir(exist_ok=True)
    for load in (read_bvh, load_motion, lambda p: read_amc(p, asf=pa), read_asf):
        with pytest.raises(IsADirectoryError, match="is a directory"):
            load(folder)
    with pytest.raises(IsADirectoryError, match="is a directory, not a motion file"):
        load_motion(fuzz_dir)


def _asf_with(old: bytes, new: bytes) -> bytes:
    assert ASF.count(old) == 1, old
    return ASF.replace(old, new)


_ASF_REGRESSIONS = {
    # IndexError
    "name without a value": (_asf_with(b"name shin\n", b"name\n"), b"     name\n", "one word"),
    # MotionFileError at line 0
    "bad root axis": (_asf_with(b"axis XYZ\n   position", b"axis XYY\n   position"), b"   axis XYY", "axis order"),
    # endless loop with growing memory (the walk from the root went round the cycle)
    "hierarchy cycle": (_asf_with(b"    hip shin\n", b"    hip shin\n    shin hip\n"), b"    shin hip", "two parents"),
    # ValueError from the Skeleton ("comes before its parent")
    "two parents": (_asf_with(b"    hip shin\n", b"    hip shin\n    spine shin\n"), b"    spine shin", "two parents"),
    # the second block replaced the first: shin lost its DOF, the AMC's shin line then "expected 0 numbers"
    "bone twice": (_asf_with(b"name spine", b"name shin").replace(b"root hip spine", b"root hip"),
                   b"name shin\n     direction 0 1 0\n", "twice"),
    # endless loop: the hierarchy walk took the bone's children to be the root's
    "bone named root": (_asf_with(b"name spine\n     direction 0 1 0\n     length 8\n     axis 0 0 0 XYZ\n",
                                  b"name root\n     direction 0 1 0\n     length 8\n     axis 0 0 0 XYZ\n  dof rx\n")
                        .replace(b"root hip spine", b"root hip").replace(b"    hip shin", b"    hip shin root"),
                        b"     name root", "reserved"),
    # ValueError "duplicate state block" (the AMC below renames hip too)
    "bone named base": (ASF.replace(b"hip", b"base.rotation"), b"     name base.", "reserved"),
    # loaded, metres = value * 0.0254 / 1e-300 (4e299 m); a larger value overflowed to inf
    "tiny length unit": (_asf_with(b"length 0.45", b"length 1e-300"), b"  length 1e-300", "length unit"),
    # RuntimeWarning: the direction's norm overflowed (inf, so the bone's direction became 0)
    "huge direction": (_asf_with(b"direction 0 1 0", b"direction 0 1e308 0"), b"     direction 0 1e308", "beyond"),
    # NaN joint limits were accepted
    "nan limits": (_asf_with(b"(-10.0 170.0)", b"(nan 170.0)"), b"    limits (nan", "NaN limits"),
    # ValueError from the Bone ("bad dofs")
    "dof twice": (_asf_with(b"dof rx ry rz", b"dof rx rx rz"), b"    dof rx rx", "twice"),
    # hierarchy errors had no line
    "unknown child": (_asf_with(b"    hip shin\n", b"    hip shin tail\n"), b"    hip shin tail", "unknown bone"),
}


@pytest.mark.parametrize("name", list(_ASF_REGRESSIONS))
def test_asf_regressions(fuzz_dir: Path, name: str) -> None:
    data, at, match = _ASF_REGRESSIONS[name]
    amc = AMC.replace(b"hip", b"base.rotation") if name == "bone named base" else AMC
    pa, pm = _write(fuzz_dir, ".asf", data), _write(fuzz_dir, "_120.amc", amc)
    err = expect_error(lambda: read_amc(pm, asf=pa), {pa: data, pm: amc}, match)
    assert err.path == str(pa)
    assert err.line == (None if at is None else _line_of(data, at))


@pytest.mark.parametrize("number", [b"\xb2", b"1" + b"0" * 5000])
def test_amc_frame_number_regressions(fuzz_dir: Path, number: bytes) -> None:
    """A frame 'number' that ``str.isdigit`` accepts but ``int`` does not: was ValueError."""
    data = AMC.replace(b"\n2\n", b"\n" + number + b"\n")
    pa, pm = _write(fuzz_dir, ".asf", ASF), _write(fuzz_dir, "_120.amc", data)
    with pytest.raises(MotionFileError, match="frame number") as e:
        read_amc(pm, asf=pa)
    assert e.value.line == _line_of(data, number)


def test_amc_line_numbers_count_only_line_breaks(fuzz_dir: Path) -> None:
    """A form feed in a header comment cut it in two: a stray data line ("data before the first frame
    number", line 2), and every later line number shifted by one."""
    data = AMC.replace(b"# tiny motion", b"# tiny\x0cmotion").replace(b"shin 46.0", b"shin 4x6")
    pa, pm = _write(fuzz_dir, ".asf", ASF), _write(fuzz_dir, "_120.amc", data)
    with pytest.raises(MotionFileError, match="expected numbers") as e:
        read_amc(pm, asf=pa)
    assert e.value.line == _line_of(data, b"shin 4x6") == 11


def test_amc_huge_value_regression(fuzz_dir: Path) -> None:
    """1e308 units loaded as a base 5.6e306 m away (and overflow to inf for a small length unit)."""
    data = AMC.replace(b"root 1.1 17.1", b"root 1e308 17.1")
    pa, pm = _write(fuzz_dir, ".asf", ASF), _write(fuzz_dir, "_120.amc", data)
    err = expect_error(lambda: read_amc(pm, asf=pa), {pa: ASF, pm: data}, "beyond")
    assert err.path == str(pm) and err.line == _line_of(data, b"root 1e308")


def test_asf_cache_sees_a_rewrite_with_the_same_timestamp(fuzz_dir: Path) -> None:
    """The ASF cache was keyed on the modification time: a copy that kept the old timestamp (or a
    rewrite within the file system's timestamp resolution) returned the old skeleton."""
    import os

    pa = _write(fuzz_dir, ".asf", ASF)
    stamp = pa.stat().st_mtime_ns
    assert read_asf(pa).skeleton.bone("spine").dofs == ()
    pa.write_bytes(_asf_with(b"length 8\n     axis 0 0 0 XYZ\n  end",
                             b"length 8\n     axis 0 0 0 XYZ\n    dof rz\n  end"))
    os.utime(pa, ns=(stamp, stamp))
    assert read_asf(pa).skeleton.bone("spine").dofs == ("z",)

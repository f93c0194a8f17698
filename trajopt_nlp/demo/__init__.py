"""The demo motion shipped with the package: one second of one HDM05 clip, for ``trajopt-nlp predict``.

``trajopt-nlp predict`` without a file starts from a real person standing and reaching, not from a
made-up pose: the first second of HDM05 ``HDM_dg_grabHighR_012_120.amc`` (train actor dg steps to a
shelf and reaches up with the right hand). It is a train-actor clip on purpose: the test actors'
(mm, tr) clips are the evaluation set and stay out of the package; being in the model's training
data makes the demo an in-sample example, which the README says.

The excerpt is the clip's first 120 frames (1 s at 120 Hz), trimmed and otherwise unchanged (the
frame lines are copied byte for byte), with the actor's ASF beside it; ``predict`` resamples it to
the model's 24 Hz like any user file. HDM05 is CC BY-SA 3.0, see ``README.md`` in this folder.
:func:`write_excerpt` (``python -m trajopt_nlp.demo``) regenerates both files from the original data.
"""

from __future__ import annotations

import argparse
import re
import shutil
from collections.abc import Sequence
from pathlib import Path

from trajopt_nlp.data import Motion, load_motion
from trajopt_nlp.data.errors import MotionFileError

#: Folder of the shipped demo files (inside the installed package).
DEMO_DIR = Path(__file__).resolve().parent
#: The source clip, relative to the HDM05 folder, and the excerpt: its frames ``START .. START + FRAMES - 1``
#: (0-based; at 120 Hz, so 1 s).
SOURCE_CLIP = "dg/HDM_dg_grabHighR_012_120.amc"
START, FRAMES = 0, 120
#: The shipped excerpt and its skeleton (the names keep HDM05's pattern, so the ASF and the 120 Hz are
#: found from the AMC's name as for any HDM05 file).
DEMO_AMC = DEMO_DIR / "HDM_dg_grabHighR_012_excerpt_120.amc"
DEMO_ASF = DEMO_DIR / "HDM_dg.asf"
#: One line for the CLI.
ATTRIBUTION = (f"HDM05 {Path(SOURCE_CLIP).name}, frames {START + 1}-{START + FRAMES} of 120 Hz (1-based), "
               "CC BY-SA 3.0, Müller et al., Tech. Rep. CG-2007-2, Universität Bonn, 2007")


def demo_motion() -> Motion:
    """The shipped demo excerpt (120 frames at 120 Hz on actor dg's skeleton)."""
    return load_motion(DEMO_AMC, asf=DEMO_ASF)


def _frame_blocks(lines: list[str], path: Path) -> tuple[list[str], list[list[str]]]:
    """An AMC's header lines and its frames (each the lines after a frame number)."""
    header: list[str] = []
    frames: list[list[str]] = []
    for ln, raw in enumerate(lines, 1):
        tok = raw.split()
        if tok and len(tok) == 1 and tok[0].isdigit():
            if int(tok[0]) != len(frames) + 1:
                raise MotionFileError(str(path), ln, f"frame number {tok[0]}, expected {len(frames) + 1}")
            frames.append([])
        elif frames:
            if tok:
                frames[-1].append(raw)
        else:
            header.append(raw)
    return header, frames


def write_excerpt(data_root: str | Path, out_dir: str | Path = DEMO_DIR, *, clip: str = SOURCE_CLIP,
                  start: int = START, frames: int = FRAMES) -> tuple[Path, Path]:
    """Write the demo AMC and ASF into ``out_dir`` from the HDM05 folder ``data_root``.

    Copies the header and the lines of frames ``start .. start + frames - 1`` (0-based) of ``clip``
    byte for byte (Latin-1), renumbers the frames from 1, adds a comment naming the source, and
    copies the actor's ASF unchanged. The defaults regenerate the shipped files.
    """
    src = Path(data_root) / clip
    if not src.is_file():
        raise FileNotFoundError(f"source clip not found: {src} (pass the HDM05 folder)")
    m = re.match(r"^(HDM_[A-Za-z]+)_(.+)_(\d+)\.amc$", src.name)
    if m is None:
        raise ValueError(f"{src.name} is not an HDM05 clip name (HDM_<actor>_<motion>_<fps>.amc)")
    header, blocks = _frame_blocks(src.read_text(encoding="latin-1").splitlines(), src)
    if not 0 <= start < start + frames <= len(blocks):
        raise ValueError(f"{src} has {len(blocks)} frames; the excerpt {start}..{start + frames - 1} does not fit")
    note = (f"# Excerpt of HDM05 {src.name} (CC BY-SA 3.0; Mueller et al., Documentation Mocap Database HDM05, "
            f"CG-2007-2, Univ. Bonn, 2007): its frames {start + 1}..{start + frames} (1-based), renumbered from 1, "
            "values unchanged. Made by python -m trajopt_nlp.demo.")
    out_lines = [*header[:1], note, *header[1:]]
    for n, block in enumerate(blocks[start:start + frames], 1):
        out_lines += [str(n), *block]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    amc = out_dir / f"{m.group(1)}_{m.group(2)}_excerpt_{m.group(3)}.amc"
    asf = out_dir / f"{m.group(1)}.asf"
    amc.write_text("\n".join(out_lines) + "\n", encoding="latin-1")
    shutil.copyfile(src.parent / asf.name, asf)
    return amc, asf


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m trajopt_nlp.demo [--data HDM05] [--out DIR]``: regenerate the shipped excerpt."""
    from trajopt_nlp.dataset import default_data_root

    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.demo", description=main.__doc__)
    p.add_argument("--data", type=Path, default=None, help="HDM05 folder (default ../shared/data/hdm05)")
    p.add_argument("--out", type=Path, default=DEMO_DIR, help="output folder (default: the package's demo/)")
    args = p.parse_args(argv)
    for path in write_excerpt(args.data or default_data_root(), args.out):
        print(f"wrote {path} ({path.stat().st_size} bytes)")
    return 0

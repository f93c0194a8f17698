"""``trajopt-nlp`` command line: one argparse sub-command per task.

To add a sub-command, write ``_add_<name>(parser)`` (its arguments) and ``_run_<name>(args) -> int``
and append one :class:`Command` to :data:`COMMANDS`; import heavy modules (torch, casadi) inside
``_run_<name>`` so ``show`` and ``--help`` stay fast. Expected failures (missing or corrupt files, bad
values) end in a one-line message on stderr and exit status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from trajopt_nlp.data.errors import MotionFileError

#: Exit status for a usage error or a bad input file (argparse uses 2 as well).
EXIT_USAGE = 2

#: Exceptions that mean "bad input", reported in one line; anything else is a bug and keeps its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (MotionFileError, FileNotFoundError, IsADirectoryError,
                                                PermissionError, ValueError, IndexError)


@dataclass(frozen=True)
class Command:
    """A sub-command: its name, one-line help, argument setup and implementation."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# ----------------------------------------------------------------------------- show


def _frame_list(text: str) -> list[int]:
    try:
        frames = [int(t) for t in text.split(",") if t.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated frame numbers, got {text!r}") from e
    if not frames:
        raise argparse.ArgumentTypeError("no frame numbers given")
    return frames


def _units(text: str) -> str | float:
    try:
        return float(text)
    except ValueError:
        return text


def _add_show(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="motion file: .amc (with its .asf) or .bvh")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.add_argument("--frames", type=_frame_list, default=None,
                   help="comma-separated frame indices, e.g. 0,60,120 (default: 4 evenly spaced)")
    p.add_argument("--asf", type=Path, default=None, help="ASF skeleton for an AMC (default: found beside it)")
    p.add_argument("--units", type=_units, default="auto",
                   help="BVH length unit: auto, m, cm, cmu or metres per unit (default: auto)")
    p.add_argument("--title", default=None, help="figure title (default: the file name)")


def _run_show(args: argparse.Namespace) -> int:
    from trajopt_nlp.data import load_motion
    from trajopt_nlp.plotting import plot_skeleton_frames

    kwargs = {"units": args.units} if args.file.suffix.lower() == ".bvh" else {}
    motion = load_motion(args.file, asf=args.asf, **kwargs)
    out = plot_skeleton_frames(motion, args.frames, args.out, title=args.title)
    print(f"wrote {out} ({len(motion)} frames at {motion.fps:g} Hz)")
    return 0


# ----------------------------------------------------------------------------- registry

#: All sub-commands, in ``--help`` order. Add new ones here (train, evaluate, predict, bench, ...).
COMMANDS: list[Command] = [
    Command("show", "plot a motion file's skeleton at a few frames into a PNG", _add_show, _run_show),
]


def build_parser(commands: Sequence[Command] | None = None) -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per :class:`Command`."""
    parser = argparse.ArgumentParser(prog="trajopt-nlp", description="Goal-conditioned human motion prediction.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for cmd in COMMANDS if commands is None else commands:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``trajopt-nlp`` and ``python -m trajopt_nlp``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args._run(args) or 0)
    except USER_ERRORS as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"trajopt-nlp {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

"""Errors raised by the motion loaders, the line numbering they refer to, and the range of a number."""

from __future__ import annotations

from pathlib import Path

#: Largest magnitude a number in a motion or skeleton file may have. Real values (angles in
#: degrees, lengths in millimetres) are far below; larger ones are corruption, and unit
#: conversions of values near the float limit (1.8e308) would overflow to inf.
MAX_ABS_VALUE = 1e9


class MotionFileError(ValueError):
    """A motion or skeleton file is corrupt, truncated or unsupported; names the file and line.

    ``line`` is 1-based and counts lines as :func:`read_lines` does (as editors and ``grep -n`` do).
    It is ``None`` only where no line can be named: an empty file, or an error of the whole file
    rather than of one line (no ``:bonedata`` or ``:hierarchy``, no frames at all; a file that ends
    too early names its last line). Whatever the bytes, the readers raise this for a bad file, never
    an ``IndexError``, ``UnicodeDecodeError``, ``RecursionError`` or numpy warning
    (``tests/test_fuzz_parsers.py`` checks it on fuzzed files).
    """

    def __init__(self, path: str, line: int | None, message: str) -> None:
        self.path = str(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


def read_lines(path: str | Path) -> list[str]:
    """The lines of a text file as the readers number them (``MotionFileError.line``).

    Decoded as Latin-1, so any byte string reads (mocap headers are often not UTF-8). Only ``\\n``,
    ``\\r\\n`` and ``\\r`` end a line, as in an editor: ``str.splitlines`` would also break at form
    feeds, ``\\x1c``-``\\x1e`` and ``\\x85`` (a cp1252 ellipsis) and shift every later line number.
    """
    return decode_lines(Path(path).read_bytes())


def decode_lines(data: bytes) -> list[str]:
    """:func:`read_lines` of a file's bytes."""
    lines = data.decode("latin-1").replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines[-1] == "":  # a final line break ends the last line, it does not start a new one
        lines.pop()
    return lines

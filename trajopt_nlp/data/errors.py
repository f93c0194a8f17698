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


def check_file(path: str | Path, kind: str) -> Path:
    """``path`` as a :class:`Path` if it is a file; else :class:`IsADirectoryError` (a folder given as
    the file) or :class:`FileNotFoundError`, naming ``kind`` (e.g. ``"BVH"``)."""
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(f"{p} is a directory, not a {kind} file")
    if not p.is_file():
        raise FileNotFoundError(f"{kind} file not found: {p}")
    return p


#: Byte-order marks a text editor may put before the first line, and the encoding they announce.
BOMS = ((b"\xef\xbb\xbf", "utf-8"), (b"\xff\xfe", "utf-16-le"), (b"\xfe\xff", "utf-16-be"))


def read_lines(path: str | Path) -> list[str]:
    """The lines of a text file as the readers number them (``MotionFileError.line``).

    Decoded as UTF-8 where the bytes are valid UTF-8 (joint names in any script), else as Latin-1, so any
    byte string reads (mocap headers are often not UTF-8); after a byte-order mark (UTF-8 or UTF-16, as
    Windows tools write) the mark is dropped and the text decoded in its encoding (Latin-1 again if it is
    not valid there). Only ``\\n``, ``\\r\\n`` and ``\\r``
    end a line, as in an editor: ``str.splitlines`` would also break at form feeds,
    ``\\x1c``-``\\x1e`` and ``\\x85`` (a cp1252 ellipsis) and shift every later line number. A file
    with nothing but white space raises :class:`MotionFileError` ("empty file").
    """
    return decode_lines(Path(path).read_bytes(), path)


def decode_lines(data: bytes, path: str | Path | None = None) -> list[str]:
    """:func:`read_lines` of a file's bytes (``path`` names the file in the empty-file error)."""
    text = None
    for bom, encoding in BOMS:
        if data.startswith(bom):
            data = data[len(bom):]
            try:
                text = data.decode(encoding)
            except UnicodeDecodeError:
                text = None
            break
    if text is None:  # no byte-order mark: UTF-8 where the bytes are UTF-8 (ASCII is), else Latin-1 (HDM05's headers)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
    if path is not None and not text.strip():
        raise MotionFileError(str(path), None, "empty file" if not text else "empty file (only white space)")
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines[-1] == "":  # a final line break ends the last line, it does not start a new one
        lines.pop()
    return lines

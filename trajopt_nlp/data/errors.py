"""Errors raised by the motion loaders."""


class MotionFileError(ValueError):
    """A motion or skeleton file is corrupt, truncated or unsupported; names the file and line."""

    def __init__(self, path: str, line: int | None, message: str) -> None:
        self.path = str(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")

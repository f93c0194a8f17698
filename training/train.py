"""Script entry point of ``trajopt-nlp train``: ``python -m training.train ...`` or ``python training/train.py ...``.

The training code (:class:`~trajopt_nlp.training.TrainConfig`, :func:`~trajopt_nlp.training.train`, the
recipe in its docstring) lives in :mod:`trajopt_nlp.training`, so the installed library needs nothing
outside ``trajopt_nlp``; this file only keeps the source tree's old command working.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: import the library of this source tree, not another install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trajopt_nlp.training import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

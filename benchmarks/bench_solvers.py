"""Script entry point of ``trajopt-nlp bench``: ``python -m benchmarks.bench_solvers ...`` (or as a file).

The solver benchmark lives in :mod:`trajopt_nlp.benchmark`, so the installed library needs nothing outside
``trajopt_nlp``; this file only keeps the source tree's old command working. Results go to
``benchmarks/results/solvers.{json,md}`` by default.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: import the library of this source tree, not another install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trajopt_nlp.benchmark import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

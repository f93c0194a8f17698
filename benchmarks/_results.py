"""The command line of a benchmark that writes one JSON and one markdown file under benchmarks/results/."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path


def results_main(argv: list[str] | None, doc: str, name: str, run: Callable[[], dict],
                 markdown: Callable[[dict], str]) -> int:
    """Parse ``--json`` / ``--markdown`` (default ``benchmarks/results/NAME.json`` and ``.md``), run the benchmark,
    write both files and print the markdown."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--json", type=Path, default=Path(f"benchmarks/results/{name}.json"))
    p.add_argument("--markdown", type=Path, default=Path(f"benchmarks/results/{name}.md"))
    args = p.parse_args(argv)
    out = run()
    args.json.write_text(json.dumps(out, indent=1))
    args.markdown.write_text(markdown(out))
    print(markdown(out))
    return 0

"""The library stands alone: its CLI imports nothing from the source tree's ``training/`` or ``benchmarks/``.

Each check runs in a fresh interpreter from the repository root, where ``training`` and ``benchmarks`` are
importable (the current folder is on ``sys.path``), so any import of them, direct or indirect, shows up in
``sys.modules``. The thin scripts left in those folders still run and reach the library's commands.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOREIGN = ("training", "benchmarks")

_PROBE = """
import contextlib, io, json, sys
import trajopt_nlp.cli as cli
cli.build_parser()
seen = {"parser": sorted(m for m in sys.modules if m.split(".")[0] in FOREIGN)}
for argv in (["--help"], ["train", "--help"], ["bench", "--help"]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        cli.main(argv)
    seen[" ".join(argv)] = {"help": out.getvalue(),
                            "foreign": sorted(m for m in sys.modules if m.split(".")[0] in FOREIGN)}
print(json.dumps(seen))
""".replace("FOREIGN", repr(set(FOREIGN)))


def _run(args: list[str], cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=120)


def test_cli_imports_no_training_or_benchmarks_module() -> None:
    """Building the parser, ``--help``, ``train --help`` and ``bench --help`` import neither package."""
    r = _run(["-c", _PROBE])
    assert r.returncode == 0, r.stderr[-2000:]
    seen = json.loads(r.stdout.splitlines()[-1])
    assert seen.pop("parser") == []
    assert set(seen) == {"--help", "train --help", "bench --help"}
    for argv, got in seen.items():
        assert got["foreign"] == [], argv
        assert got["help"].startswith("usage: trajopt-nlp"), argv  # the help really was printed
    assert "--train-files" in seen["train --help"]["help"] and "--max-minutes" in seen["train --help"]["help"]
    assert "--solvers" in seen["bench --help"]["help"] and "--online-clips" in seen["bench --help"]["help"]


def test_the_probe_sees_a_foreign_import() -> None:
    """The check above can fail: importing the thin training script is visible in ``sys.modules``."""
    r = _run(["-c", "import sys, training.train; print(sorted(m for m in sys.modules if m.split('.')[0] in "
              f"{set(FOREIGN)!r}), 'trajopt_nlp.training' in sys.modules)"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["['training',", "'training.train']", "True"]


@pytest.mark.parametrize("args,expect", [
    (["-m", "training.train", "--help"], "--train-files"),
    (["benchmarks/bench_solvers.py", "--help"], "--online-clips"),
    (["-m", "trajopt_nlp.benchmark", "--help"], "--online-clips"),  # what the alpaqa probe runs
])
def test_thin_scripts_and_library_modules_run(args: list[str], expect: str) -> None:
    r = _run(args)
    assert r.returncode == 0, r.stderr[-2000:]
    assert expect in r.stdout


def test_script_file_uses_the_library_beside_it(tmp_path: Path) -> None:
    """``python training/train.py`` imports the ``trajopt_nlp`` of its own source tree, from any folder."""
    code = ("import runpy, sys; sys.argv = ['train.py', '--help']\n"
            f"try:\n    runpy.run_path({str(ROOT / 'training' / 'train.py')!r}, run_name='__main__')\n"
            "except SystemExit:\n    pass\n"
            "import trajopt_nlp; print('LIB=' + trajopt_nlp.__file__)")
    r = _run(["-c", code], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    lib = next(ln for ln in r.stdout.splitlines() if ln.startswith("LIB="))[4:]
    assert Path(lib).resolve() == (ROOT / "trajopt_nlp" / "__init__.py").resolve()

"""``pip install .`` (not editable) gives a working ``trajopt-nlp predict``: the model and demo ship inside.

Builds the wheel from a copy of the source (so the checkout stays clean), checks its contents,
installs it with ``--no-deps --no-index`` into a fresh venv that takes its dependencies from this
environment (offline), and runs the console script from an empty folder. It fails, never skips,
when a step cannot run.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: What the build reads (pyproject.toml lists the packages; README.md is the long description), plus the
#: source tree's training/ and benchmarks/ script folders, which must stay out of the wheel.
BUILD_INPUTS = ("pyproject.toml", "README.md", "trajopt_nlp", "models", "training", "benchmarks")
#: Top-level names the wheel may install (generic ones like ``training`` would clash in site-packages).
TOP_LEVEL = {"trajopt_nlp"}
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "dist")


def _run(cmd: list[str], cwd: Path, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, (f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n"
                               f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return r


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in BUILD_INPUTS:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=IGNORE)
        else:
            shutil.copy2(p, src / name)
    out = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", "-w",
          str(out), str(src)], cwd=src)
    (whl,) = out.glob("trajopt_nlp-*.whl")
    return whl


def test_wheel_ships_model_demo_and_every_module(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("trajopt_nlp/models/hdm05_gru.pt", "trajopt_nlp/models/README.md", "trajopt_nlp/py.typed",
              "trajopt_nlp/demo/HDM_dg_grabHighR_012_excerpt_120.amc", "trajopt_nlp/demo/HDM_dg.asf",
              "trajopt_nlp/demo/README.md", "trajopt_nlp/demo/LICENSE"):
        assert f in names, f
    size = {i.filename: i.file_size for i in zipfile.ZipFile(wheel).infolist()}
    assert size["trajopt_nlp/models/hdm05_gru.pt"] == (ROOT / "models" / "hdm05_gru.pt").stat().st_size
    source = {p.relative_to(ROOT).as_posix() for p in (ROOT / "trajopt_nlp").rglob("*.py")}
    missing = sorted(source - names)
    assert not missing, f"modules not in the wheel (add their package to pyproject.toml): {missing}"
    assert not any(n.startswith(("tests/", "models/")) for n in names)
    top = {n.split("/", 1)[0] for n in names if not n.split("/", 1)[0].endswith((".dist-info", ".data"))}
    assert top == TOP_LEVEL, f"the wheel installs other top-level packages: {sorted(top - TOP_LEVEL)}"


def test_installed_wheel_predicts_from_an_empty_folder(wheel: Path, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)], cwd=tmp_path)
    py = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path)
    # dependencies from this environment (a venv's packages are not "system" ones): its site dirs, with
    # their .pth files (pinocchio's cmeel needs them); the venv's own site-packages stays first
    dirs = [d for d in site.getsitepackages() if Path(d).is_dir()]
    Path(purelib.stdout.strip(), "_test_deps.pth").write_text(
        "".join(f"import site; site.addsitedir({d!r})\n" for d in dirs))
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)],
         cwd=tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "TRAJOPT_NLP_MODEL", "VIRTUAL_ENV")}
    where = _run([str(py), "-c", "import trajopt_nlp.checkpoint as c; print(c.__file__); "
                  "print(c.default_model_path())"], cwd=empty, env=env)
    mod, model = where.stdout.split()
    assert Path(mod).is_relative_to(venv) and Path(model).is_relative_to(venv), where.stdout
    exe = venv / ("Scripts/trajopt-nlp.exe" if os.name == "nt" else "bin/trajopt-nlp")
    r = _run([str(exe), "predict", "--out", "x.png"], cwd=empty, env=env, timeout=300)
    assert "status: solved" in r.stdout and "demo clip" in r.stdout
    assert (empty / "x.png").stat().st_size > 20000
    assert sorted(p.name for p in empty.iterdir()) == ["x.png"]

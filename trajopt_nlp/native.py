"""Compiled C code, built once and cached on disk by content hash: the decoder's kernels
(:mod:`trajopt_nlp.export`) and the forward kinematics (:mod:`trajopt_nlp.kinematics.symbolic`).

The cache folder is ``$TRAJOPT_NLP_CACHE/kernels`` (default ``~/.cache/trajopt_nlp/kernels``, or a
temporary folder where that cannot be written); a library is keyed by its source, the compiler, the
flags, this machine and the CasADi version, and written atomically, so concurrent builders never see
half a file.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import casadi as ca

KERNEL_FLAGS = ("-O3", "-march=native")


class CBuild:
    """Find a working C compiler and build shared libraries, cached on disk by content hash."""

    @staticmethod
    def compiler() -> str | None:
        for cand in (os.environ.get("CC"), "gcc", "cc", "clang"):
            if cand and shutil.which(cand):
                return cand
        return None

    @staticmethod
    def cache_dir() -> Path:
        root = os.environ.get("TRAJOPT_NLP_CACHE") or os.path.join(
            os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "trajopt_nlp")
        path = Path(root) / "kernels"
        try:
            path.mkdir(parents=True, exist_ok=True)
            return path
        except OSError:
            path = Path(tempfile.gettempdir()) / "trajopt_nlp_kernels"
            path.mkdir(parents=True, exist_ok=True)
            return path

    @classmethod
    def build(cls, source: str, blobs: dict[str, bytes] | None = None,
              flags: tuple[str, ...] = KERNEL_FLAGS) -> Path:
        """Compile ``source`` (``@DIR@`` = a folder holding ``blobs``) to a shared library, cached."""
        cc = cls.compiler()
        if cc is None:
            raise RuntimeError("no C compiler found (set $CC)")
        blobs = blobs or {}
        h = hashlib.sha256("\0".join((source, cc, *flags, platform.node(), platform.machine(),
                                       ca.__version__)).encode())
        for name in sorted(blobs):
            h.update(name.encode())
            h.update(blobs[name])
        lib = cls.cache_dir() / f"gru_{h.hexdigest()[:24]}.so"
        if lib.is_file():
            return lib
        with tempfile.TemporaryDirectory() as tmp:
            for name, data in blobs.items():
                (Path(tmp) / name).write_bytes(data)
            src = Path(tmp) / "k.c"
            src.write_text(source.replace("@DIR@", tmp))
            out = Path(tmp) / "k.so"
            cmd = [cc, *flags, "-fPIC", "-shared", str(src), "-o", str(out)]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0 and "-march=native" in flags:  # e.g. a compiler without it
                cmd = [c for c in cmd if c != "-march=native"]
                res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"C compilation failed: {' '.join(cmd)}\n{res.stderr[-2000:]}")
            part = lib.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
            try:
                shutil.copyfile(out, part)
                os.replace(part, lib)  # atomic: concurrent builders never see half a file
            except OSError as err:  # e.g. a read-only cache: the callers fall back as without a compiler
                raise RuntimeError(f"cannot write {lib} ({err}); set $TRAJOPT_NLP_CACHE to a writable folder") from err
        return lib

"""Point Dr.Jit (Sionna RT's engine) at a usable LLVM before it loads.

Dr.Jit's CPU backend loads the system's libLLVM at run time. With LLVM 15 (Debian 12's default) it
aborts the whole process ("LLVM ERROR: Cannot select ... fminimum"); LLVM 19 works. Dr.Jit reads
``DRJIT_LIBLLVM_PATH`` when it starts, so this module sets it, if unset, to the first LLVM >= 19 found
in the usual Linux places. Only ``os`` is imported: ``import skyharvest`` stays fast.
"""

from __future__ import annotations

import glob
import os
import sys

ENV = "DRJIT_LIBLLVM_PATH"
VERSIONS = (19, 20, 21, 22)  # 19 is the one checked (Debian 12 package libllvm19); later ones are accepted
INSTALL_HINT = ("on Debian/Ubuntu `apt-get install libllvm19`; elsewhere install LLVM >= 19 and set "
                f"{ENV}=/path/to/libLLVM.so")


def find_libllvm() -> str | None:
    """Path of an LLVM >= 19 shared library in the usual Linux locations, or None."""
    for v in VERSIONS:
        patterns = (f"/usr/lib/*-linux-gnu/libLLVM-{v}.so", f"/usr/lib/llvm-{v}/lib/libLLVM-{v}.so",
                    f"/usr/lib/llvm-{v}/lib/libLLVM.so", f"/usr/lib64/libLLVM-{v}.so", f"/usr/lib/libLLVM-{v}.so",
                    f"/usr/lib/*-linux-gnu/libLLVM.so.{v}*", f"/usr/lib64/libLLVM.so.{v}*")
        for pattern in patterns:
            hits = sorted(p for p in glob.glob(pattern) if os.path.isfile(p))
            if hits:
                return hits[0]
    return None


def configure() -> str | None:
    """Set DRJIT_LIBLLVM_PATH if it is unset and a suitable LLVM exists (Linux only); return the path in use."""
    if os.environ.get(ENV):
        return os.environ[ENV]
    if not sys.platform.startswith("linux"):
        return None  # Dr.Jit finds Homebrew's LLVM on macOS by itself
    path = find_libllvm()
    if path is not None:
        os.environ[ENV] = path
    return path


if __name__ == "__main__":  # `python _llvm.py`: exit 0 and print the path if a suitable LLVM is found (Makefile)
    found = os.environ.get(ENV) or find_libllvm()
    print(found or "")
    sys.exit(0 if found else 1)

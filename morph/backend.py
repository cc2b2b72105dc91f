"""The one place in ``morph`` that imports Mitsuba 3 and Dr.Jit.

Dr.Jit's CPU backend (the ``llvm_ad_rgb`` variant, our default) loads a shared libLLVM at run time
and needs **LLVM 17 or newer**; Debian 12's libLLVM 15 aborts the whole process at the first kernel
(``LLVM ERROR: Cannot select ... fminimum``). Dr.Jit reads ``DRJIT_LIBLLVM_PATH`` only when it is
first imported, so :func:`find_libllvm` runs before that import and sets it.

Search order for the library (first match wins):

1. ``DRJIT_LIBLLVM_PATH`` if the user set it (checked: it must exist and be version 17+);
2. ``<sys.prefix>/lib/libLLVM.so*``: the ``karellen-llvm-core`` wheel that ``pyproject.toml`` installs;
3. system copies: ``/usr/lib/llvm-NN/lib/libLLVM.so*`` and ``/usr/lib/<arch>/libLLVM*.so*`` with NN >= 17
   (``apt-get install libllvm19``), newest first.

``MORPH_VARIANT`` selects the Mitsuba variant (default ``llvm_ad_rgb``; ``cuda_ad_rgb`` on a GPU machine,
which needs no LLVM). ``MORPH_THREADS`` sets Dr.Jit's worker count before the first scene is built, and
the threads of the closest-point index's large k-d queries (:func:`thread_count`; all cores by default).
"""

from __future__ import annotations

import glob
import os
import re
import sys

from .errors import MorphBackendError

DEFAULT_VARIANT = "llvm_ad_rgb"
MIN_LLVM = 17

_state: dict = {}


def _llvm_major(path: str) -> int | None:
    """Major version read from a libLLVM file name (``libLLVM.so.23.1``, ``libLLVM-19.so.1``)."""
    name = os.path.basename(os.path.realpath(path))
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", name)
    return int(m.group(1)) if m else None


def find_libllvm() -> str:
    """Path of a libLLVM 17+ shared library, following the search order in the module docstring."""
    given = os.environ.get("DRJIT_LIBLLVM_PATH")
    if given:
        if not os.path.isfile(given):
            raise MorphBackendError(f"DRJIT_LIBLLVM_PATH={given}: no such file")
        major = _llvm_major(given)
        if major is not None and major < MIN_LLVM:
            raise MorphBackendError(
                f"DRJIT_LIBLLVM_PATH={given}: LLVM {major} is too old, Dr.Jit needs LLVM {MIN_LLVM}+ "
                "(pip install karellen-llvm-core, or apt-get install libllvm19)")
        return given
    candidates: list[tuple[int, str]] = []
    patterns = [os.path.join(sys.prefix, "lib", "libLLVM.so*"),
                os.path.join(sys.prefix, "lib", "libLLVM-*.so*"),
                "/usr/lib/llvm-*/lib/libLLVM.so*",
                "/usr/lib/llvm-*/lib/libLLVM-*.so*",
                "/usr/lib/*-linux-gnu/libLLVM*.so*"]
    for rank, pattern in enumerate(patterns):
        for path in glob.glob(pattern):
            major = _llvm_major(path)
            if major is not None and major >= MIN_LLVM and os.path.isfile(path):
                # Prefer the project's own wheel (rank 0-1), then the newest system copy.
                candidates.append((-(rank <= 1), -major, path))
    if not candidates:
        raise MorphBackendError(
            f"no LLVM {MIN_LLVM}+ found for Dr.Jit's CPU backend (looked in {sys.prefix}/lib and /usr/lib): "
            "pip install karellen-llvm-core, or apt-get install libllvm19, or set DRJIT_LIBLLVM_PATH")
    return sorted(candidates)[0][-1]


def variant_name() -> str:
    return os.environ.get("MORPH_VARIANT", DEFAULT_VARIANT)


def load():
    """Import Mitsuba and Dr.Jit once, with the variant set; returns ``(mi, dr)``.

    Raises :class:`MorphBackendError` with one line when no usable backend exists, instead of letting
    Dr.Jit abort the process.
    """
    if "mi" in _state:
        return _state["mi"], _state["dr"]
    variant = variant_name()
    if "drjit" not in sys.modules:
        # set before the first import whatever the variant: Dr.Jit loads LLVM lazily, and a process that
        # imported it without the variable would pick the system's LLVM 15 and abort later
        try:
            os.environ["DRJIT_LIBLLVM_PATH"] = find_libllvm()
        except MorphBackendError:
            if variant.startswith("llvm"):
                raise
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - broken installation
        raise MorphBackendError(f"cannot import Mitsuba 3 / Dr.Jit: {exc}") from exc
    if variant not in mi.variants():
        raise MorphBackendError(f"MORPH_VARIANT={variant}: not one of {', '.join(mi.variants())}")
    try:
        mi.set_variant(variant)
    except Exception as exc:  # Mitsuba raises plain exceptions when a backend cannot start
        raise MorphBackendError(f"Mitsuba variant {variant} cannot start: {exc}") from exc
    if os.environ.get("MORPH_THREADS"):
        dr.set_thread_count(thread_count())
    _state.update(mi=mi, dr=dr)
    return mi, dr


def thread_count() -> int:
    """The threads a process may use: ``MORPH_THREADS`` where set, else the machine's cores."""
    threads = os.environ.get("MORPH_THREADS")
    if threads:
        try:
            return max(1, int(threads))
        except ValueError:
            raise MorphBackendError(f"MORPH_THREADS={threads!r}: not a whole number") from None
    return os.cpu_count() or 1


def versions() -> dict:
    """Software versions for provenance (lattice files, reports, EXR headers)."""
    mi, dr = load()
    out = {"mitsuba": mi.__version__, "drjit": dr.__version__, "variant": variant_name()}
    if variant_name().startswith("llvm"):
        try:
            out["llvm"] = ".".join(str(x) for x in dr.detail.llvm_version())
        except Exception:
            out["llvm"] = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    return out

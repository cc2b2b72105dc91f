"""Without a usable LLVM the tool says so in one line (exit 3) instead of letting Dr.Jit abort."""

import pytest

from morph import backend
from morph.errors import MorphBackendError


def test_llvm_search_finds_17_or_newer():
    path = backend.find_libllvm()
    major = backend._llvm_major(path)
    assert major is not None and major >= backend.MIN_LLVM, path


@pytest.mark.parametrize("name,message", [("missing", "no such file"), ("libLLVM-15.so.1", "LLVM 15 is too old")])
def test_bad_llvm_is_one_line_exit_3(tmp_path, assets, morph_cli, name, message):
    target = tmp_path / name
    if name != "missing":
        target.write_bytes(b"not really a library")
    r = morph_cli("fit", assets / "khronos_duck/Duck.glb", "-o", tmp_path / "x.npz", env={"DRJIT_LIBLLVM_PATH": str(target)})
    assert r.returncode == 3, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "DRJIT_LIBLLVM_PATH" in lines[0]
    assert not (tmp_path / "x.npz").exists()


def test_unknown_variant_is_reported(monkeypatch):
    monkeypatch.setattr(backend, "_state", {})
    monkeypatch.setenv("MORPH_VARIANT", "no_such_variant")
    with pytest.raises(MorphBackendError, match="MORPH_VARIANT=no_such_variant"):
        backend.load()


def test_thread_count_reads_morph_threads(monkeypatch):
    monkeypatch.setenv("MORPH_THREADS", "3")
    assert backend.thread_count() == 3
    monkeypatch.delenv("MORPH_THREADS")
    assert backend.thread_count() >= 1
    monkeypatch.setenv("MORPH_THREADS", "many")
    with pytest.raises(MorphBackendError, match="MORPH_THREADS='many'"):
        backend.thread_count()

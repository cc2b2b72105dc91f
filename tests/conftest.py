"""Shared fixtures. Test meshes come from the asset root ``MORPH_ASSETS`` (default: ``../shared/meshes``
beside the repository). A test that needs them fails, not skips, when they are missing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MORPH_ASSETS", str(REPO.parent / "shared" / "meshes"))


@pytest.fixture(scope="session", autouse=True)
def _kernel_cache(tmp_path_factory):
    # keep Dr.Jit's kernel cache out of the user's home during tests
    os.environ["DRJIT_CACHE_DIR"] = str(tmp_path_factory.mktemp("drjit-cache"))


@pytest.fixture(scope="session")
def assets() -> Path:
    root = Path(os.environ["MORPH_ASSETS"])
    if not (root / "README.md").is_file():
        pytest.fail(f"MORPH_ASSETS={root}: the shared test meshes are missing (set MORPH_ASSETS to ../shared/meshes)")
    return root


def run_morph(*args, cwd=None, timeout=600, env=None):
    """Run the installed command line in a fresh process."""
    e = dict(os.environ)
    if env:
        e.update(env)
    return subprocess.run([sys.executable, "-m", "morph.cli", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=e)


@pytest.fixture(scope="session")
def morph_cli():
    return run_morph

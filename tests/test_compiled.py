"""wslip_drake.compiled: flat layouts, and a kernel cache that an edit to any
kernel source invalidates (numba alone keys a cached kernel on its own file)."""

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import wslip_drake
from wslip_drake.compiled import FlatLayout, kernel_sources_digest

PACKAGE = Path(wslip_drake.__file__).parent

HELPER = """
from numba import njit


@njit(cache=True)
def bump(x):
    return x + {step}
"""
KERNEL = """
from pathlib import Path

from wslip_drake.compiled import configure_kernel_cache

configure_kernel_cache(Path(__file__).parent)

from numba import njit  # noqa: E402

from helper_mod import bump  # noqa: E402


@njit(cache=True)
def kernel(x):
    return 2.0 * bump(x)
"""


def _run_kernel(folder: Path, cache_root: Path) -> float:
    env = {"PATH": "/usr/bin:/bin", "NUMBA_CACHE_DIR": str(cache_root),
           "PYTHONPATH": str(folder)}
    result = subprocess.run(
        [sys.executable, "-c", "import kernel_mod; print(kernel_mod.kernel(1.0))"],
        cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return float(result.stdout.strip())


def test_an_edited_helper_recompiles_the_kernel_that_inlines_it(tmp_path):
    folder, cache = tmp_path / "kernels", tmp_path / "cache"
    folder.mkdir()
    (folder / "helper_mod.py").write_text(textwrap.dedent(HELPER.format(step=1.0)))
    (folder / "kernel_mod.py").write_text(textwrap.dedent(KERNEL))
    assert _run_kernel(folder, cache) == 4.0
    assert _run_kernel(folder, cache) == 4.0  # from the cache
    assert len(list(cache.iterdir())) == 1
    (folder / "helper_mod.py").write_text(textwrap.dedent(HELPER.format(step=2.0)))
    assert _run_kernel(folder, cache) == 6.0  # the new helper, not the cached kernel
    assert len(list(cache.iterdir())) == 2  # a fresh folder for the new sources


def test_the_digest_follows_the_kernel_modules_only(tmp_path):
    copy = tmp_path / "wslip_drake"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    digest = kernel_sources_digest(copy)
    assert digest == kernel_sources_digest(PACKAGE)
    config = copy / "config.py"  # no kernels: an edit keeps the cache
    config.write_text(config.read_text() + "\n# an edit\n")
    assert kernel_sources_digest(copy) == digest
    legs = copy / "leg_kinematics.py"  # kernels inlined by others: a new cache
    legs.write_text(legs.read_text().replace("cache=True", "cache=True ", 1))
    assert kernel_sources_digest(copy) != digest


def test_flat_layout_offsets_and_views():
    layout = FlatLayout(("value", 4), ("jacobian", (2, 3)), ("flag", 1))
    assert layout.offsets() == (0, 4, 10, 11)
    assert layout.offsets("flag") == (10, 11)
    flat = np.arange(layout.size, dtype=float)
    np.testing.assert_array_equal(layout.view(flat, "jacobian"), [[4, 5, 6], [7, 8, 9]])
    assert flat[layout.slice("jacobian")].tolist() == [4, 5, 6, 7, 8, 9]
    layout.view(flat, "value")[:] = -1.0  # a view, not a copy
    assert flat[:4].tolist() == [-1.0] * 4
    with pytest.raises(KeyError):
        layout.view(flat, "missing")

"""Argument types of the compiled (numba) 500 Hz kernels.

The per-tick arithmetic of the leg kinematics, the state projection, the
task-space controller, the TV-LQR and the observers runs in ``numba``-compiled
functions (``@njit(signature, cache=True)``), called once per tick by their
``LeafSystem`` s with flat arrays. Each entry kernel declares its one
signature, built from the types below:

- it is compiled once, when its module is imported, and cached on disk
  (:func:`configure_kernel_cache`): the first import of new kernel sources
  takes about 20 s, later ones load the cache;
- a lazily typed kernel compiles a new specialisation for every new
  combination of argument types (a read-only array, a strided one), each
  taking seconds in the middle of a simulation (seen: 6 s in the first
  jump); with one signature a call is converted to it or fails with a
  ``TypeError``.

Inputs take any float64 (or int64) array, read-only or strided; outputs and
scratch are writable and contiguous. A kernel's flat vectors are declared
with :class:`FlatLayout`: one list of named blocks gives the kernel its
offsets and the Python side its views.
"""

import hashlib
import math
import os
from pathlib import Path

import numba
import numpy as np
from numba import types


def kernel_sources_digest(package_dir: Path) -> str:
    """A hash of every module under ``package_dir`` that defines compiled
    kernels (its source mentions ``njit``), with their relative paths."""
    digest = hashlib.sha256()
    for path in sorted(Path(package_dir).rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            digest.update(path.relative_to(package_dir).as_posix().encode() + b"\0" + text)
    return digest.hexdigest()[:16]


def configure_kernel_cache(package_dir: Path) -> Path:
    """Point numba's on-disk cache at a folder keyed by the kernel sources.

    numba keys a cached kernel on its own file only, so a kernel that inlines
    a helper from another module would load stale code after an edit to that
    helper. Keyed by :func:`kernel_sources_digest`, an edit to any kernel
    module starts a fresh folder (and one compile). The root is
    ``$NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME`` (or ``~/.cache``)
    / ``wslip_drake-numba``. Must run before the kernels are decorated.
    """
    root = os.environ.get("NUMBA_CACHE_DIR") or Path(
        os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "wslip_drake-numba"
    folder = Path(root) / kernel_sources_digest(package_dir)
    numba.config.CACHE_DIR = str(folder)
    return folder


#: This package's kernel cache (every kernel module imports this one first).
KERNEL_CACHE_DIR = configure_kernel_cache(Path(__file__).parent)


class FlatLayout:
    """Named blocks of one flat float64 vector, in order.

    ``FlatLayout(("value", 4), ("jacobian", (4, 4)))``: compiled kernels index
    by the module constants that :meth:`offsets` returns, Python code reads
    a block as an array with :meth:`view`.
    """

    def __init__(self, *blocks: tuple[str, int | tuple[int, ...]]):
        self._offset: dict[str, int] = {}
        self._shape: dict[str, tuple[int, ...]] = {}
        at = 0
        for name, shape in blocks:
            shape = (shape,) if isinstance(shape, int) else tuple(shape)
            self._offset[name], self._shape[name] = at, shape
            at += math.prod(shape)
        #: The vector's length.
        self.size = at

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._offset)

    def offsets(self, *names: str) -> tuple[int, ...]:
        """The offsets of ``names`` (all blocks if none), then the size."""
        return (*(self._offset[n] for n in (names or self.names)), self.size)

    def shape(self, name: str) -> tuple[int, ...]:
        return self._shape[name]

    def slice(self, name: str) -> slice:
        """Block ``name``'s entries of the flat vector."""
        at = self._offset[name]
        return slice(at, at + math.prod(self._shape[name]))

    def view(self, array: np.ndarray, name: str) -> np.ndarray:
        """Block ``name`` of the flat ``array``, shaped (a view)."""
        at, shape = self._offset[name], self._shape[name]
        return array[at:at + math.prod(shape)].reshape(shape)


#: A read-only input vector / matrix of float64 (any strides).
VECTOR = types.Array(types.float64, 1, "A", readonly=True)
MATRIX = types.Array(types.float64, 2, "A", readonly=True)
#: A read-only Fortran-ordered input matrix (np.dot needs contiguous operands).
MATRIX_F = types.Array(types.float64, 2, "F", readonly=True)
#: A read-only stack of float64 matrices (N, rows, columns).
TENSOR = types.Array(types.float64, 3, "A", readonly=True)
#: A read-only vector of int64 indices.
INDICES = types.Array(types.int64, 1, "A", readonly=True)
#: Writable outputs and scratch: a vector, a C- and an F-ordered matrix.
OUT_VECTOR = types.float64[::1]
OUT_MATRIX = types.float64[:, ::1]
OUT_MATRIX_F = types.float64[::1, :]
OUT_TENSOR = types.float64[:, :, ::1]
#: Scalars.
FLOAT, INT, BOOL = types.float64, types.int64, types.boolean

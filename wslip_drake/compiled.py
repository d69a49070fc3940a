"""Argument types of the compiled (numba) 500 Hz kernels.

The per-tick arithmetic of the leg kinematics, the state projection, the
task-space controller, the TV-LQR and the observers runs in ``numba``-compiled
functions (``@njit(signature, cache=True)``), called once per tick by their
``LeafSystem`` s with flat arrays. Each entry kernel declares its one
signature, built from the types below:

- it is compiled once, when its module is imported, and cached on disk
  (``__pycache__``): the first import on a new checkout takes about 20 s,
  later ones load the cache;
- a lazily typed kernel compiles a new specialisation for every new
  combination of argument types (a read-only array, a strided one), each
  taking seconds in the middle of a simulation (seen: 6 s in the first
  jump); with one signature a call is converted to it or fails with a
  ``TypeError``.

Inputs take any float64 (or int64) array, read-only or strided; outputs and
scratch are writable and contiguous.
"""

from numba import types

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

"""Call a CasADi function through its generated C code with ctypes, on preallocated buffers.

A Python call of a ``ca.Function`` costs ~40-60 us (argument conversion to DM and back, the
virtual machine), whatever the size of the function; through ctypes on dense numpy buffers
that exist already, a call costs a few microseconds plus the arithmetic. The generated C API
(CasADi's code generator) is::

    int NAME(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)

with the work sizes from ``NAME_work``. The library is built by
:func:`energympc.solvers.codegen.compile_shared` (cached by a hash of the source, never
committed). When no compiler is available (or ``ENERGYMPC_NO_CODEGEN=1``) the CasADi function
itself is called on the same buffers: same results, slower.

Example::

    fc = FastFunction(ca.Function("g", [x, y], [x * y], ["x", "y"], ["z"]))
    fc.arg["x"][:] = 2.0
    fc.arg["y"][:] = 3.0
    fc()                 # or fc.call()
    fc.res["z"]          # array([6.])
"""

from __future__ import annotations

import ctypes
import os
import warnings

import casadi as ca
import numpy as np

from .codegen import DEFAULT_FLAGS, c_source, compile_shared

# No fused multiply-add contraction: the compiled call then gives the CasADi virtual machine's
# numbers bit for bit (each a + b * c rounded twice, as the VM does), not ~1e-16 apart.
FLAGS = (*DEFAULT_FLAGS, "-ffp-contract=off")


class FastFunction:
    """``f`` (dense inputs and outputs only) evaluated on preallocated buffers.

    ``arg[i]`` / ``arg[name]``: the input buffers, ``res[j]`` / ``res[name]``: the output
    buffers, each a numpy view of the function's shape (column-major, as CasADi stores it: a
    (n, m) input ``A`` may be filled from a C-ordered (m, n) array ``B`` with
    ``arg["A"].T[...] = B``); a row or column vector is a 1-D array. Write the inputs,
    call, read the outputs (overwritten by the next call). ``compiled`` says which path runs:
    the generated C through ctypes (True) or the CasADi function (False, no compiler or
    ``compiled=False``); ``flags``: the compiler's (default :data:`FLAGS`).
    """

    def __init__(self, f: ca.Function, compiled: bool | None = None, flags: tuple = FLAGS):
        self.f = f
        self.name = f.name()
        n_in, n_out = f.n_in(), f.n_out()
        for kind, n, sp in (("input", n_in, f.sparsity_in), ("output", n_out, f.sparsity_out)):
            for i in range(n):
                if not sp(i).is_dense():
                    raise ValueError(f"FastFunction {self.name}: {kind} {i} is not dense")
        self._in = [np.zeros(f.nnz_in(i)) for i in range(n_in)]
        self._out = [np.zeros(f.nnz_out(j)) for j in range(n_out)]
        self._in_shapes = [f.size_in(i) for i in range(n_in)]
        self.arg = _views(self._in, self._in_shapes, [f.name_in(i) for i in range(n_in)])
        self.res = _views(self._out, [f.size_out(j) for j in range(n_out)],
                          [f.name_out(j) for j in range(n_out)])  # fmt: skip
        self._lib = None
        if compiled is None:
            compiled = os.environ.get("ENERGYMPC_NO_CODEGEN") != "1"
        if compiled:
            so = _library(f, tuple(flags))
            if so is not None:
                try:
                    self._load(so)
                except (OSError, AttributeError, RuntimeError) as e:  # a foreign library
                    self._lib = None
                    msg = f"energympc: {so} not usable ({e}); calling the CasADi function"
                    warnings.warn(msg, RuntimeWarning, stacklevel=2)
        self.compiled = self._lib is not None
        self.call = self._call_c if self.compiled else self._call_casadi

    def _load(self, so: str) -> None:
        lib = ctypes.CDLL(so)
        nm = self.name
        lib[f"{nm}_casadi_int_size"].restype = ctypes.c_int
        size = lib[f"{nm}_casadi_int_size"]()
        cint = {4: ctypes.c_int32, 8: ctypes.c_int64}.get(size)
        if cint is None or np.dtype(np.float64).itemsize != lib[f"{nm}_casadi_real_size"]():
            raise RuntimeError(f"FastFunction {nm}: unexpected casadi_int/real size in {so}")
        for q in ("n_in", "n_out"):
            lib[f"{nm}_{q}"].restype = cint
        if (lib[f"{nm}_n_in"](), lib[f"{nm}_n_out"]()) != (len(self._in), len(self._out)):
            raise RuntimeError(f"FastFunction {nm}: the library's n_in/n_out differ from f's")
        sz = [cint() for _ in range(4)]
        lib[f"{nm}_work"].argtypes = [ctypes.POINTER(cint)] * 4
        if lib[f"{nm}_work"](*[ctypes.byref(s) for s in sz]) != 0:
            raise RuntimeError(f"FastFunction {nm}: {nm}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (int(s.value) for s in sz)
        # arg/res hold n_in/n_out pointers followed by scratch slots the generated code uses
        self._argp = (ctypes.c_void_p * max(sz_arg, 1))()
        self._resp = (ctypes.c_void_p * max(sz_res, 1))()
        for i, a in enumerate(self._in):
            self._argp[i] = a.ctypes.data
        for j, r in enumerate(self._out):
            self._resp[j] = r.ctypes.data
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.int64 if size == 8 else np.int32)
        self._w = np.zeros(max(sz_w, 1))
        lib[f"{nm}_incref"]()  # the generated API: incref, then a checked-out memory slot
        lib[f"{nm}_checkout"].restype = ctypes.c_int
        self._mem = lib[f"{nm}_checkout"]()
        fn = lib[nm]
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._fn = fn
        self._cargs = (ctypes.addressof(self._argp), ctypes.addressof(self._resp),
                       self._iw.ctypes.data, self._w.ctypes.data, self._mem)  # fmt: skip
        self._lib = lib  # keeps the library (and the buffers' users) alive

    def __call__(self) -> None:
        """Evaluate: ``res`` from ``arg`` (``call`` is the same, one lookup less)."""
        self.call()

    def _call_c(self) -> None:
        if self._fn(*self._cargs) != 0:
            raise RuntimeError(f"FastFunction {self.name}: evaluation failed")

    def _call_casadi(self) -> None:
        args = [a.reshape(s, order="F") for a, s in zip(self._in, self._in_shapes, strict=True)]
        for buf, r in zip(self._out, self.f.call(args), strict=True):
            buf[:] = np.asarray(r, float).ravel(order="F")


# (id(f), flags) -> (f, path of its library or None): generating and hashing the C source
# costs milliseconds, so it is done once per function and process (f is kept: its id stays
# unique)
_LIBRARIES: dict[tuple[int, tuple], tuple[ca.Function, str | None]] = {}


def _library(f: ca.Function, flags: tuple) -> str | None:
    hit = _LIBRARIES.get((id(f), flags))
    if hit is None:
        so = compile_shared(c_source([f], f.name()), f.name(), flags)
        hit = _LIBRARIES[(id(f), flags)] = (f, None if so is None else str(so))
    return hit[1]


class _Views(dict):
    """Buffers by position and by name."""

    def __init__(self, views: list, names: list[str]):
        super().__init__(zip(names, views, strict=True))
        self._list = views

    def __getitem__(self, key):
        return self._list[key] if isinstance(key, int) else super().__getitem__(key)


def _views(bufs: list[np.ndarray], shapes: list, names: list[str]) -> _Views:
    views = []
    for b, (n, m) in zip(bufs, shapes, strict=True):
        v = b if 1 in (n, m) else b.reshape((n, m), order="F")
        assert np.shares_memory(v, b) or b.size == 0  # a view: writes reach the C call
        views.append(v)
    return _Views(views, names)

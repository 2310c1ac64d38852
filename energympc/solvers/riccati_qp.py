"""Python binding of the QP that flies, ``riccati.c`` (``energympc_riccati.h``), for any sizes.

riccati.c has compile-time sizes: :func:`c_source` writes a tiny ``energympc_dims.h``
(``EMS_N``, ``EMS_NX``, ``EMS_NU``) and the ``EMS_QR`` / ``EMS_QC`` defines in front of the
header and the solver, and :func:`library` builds that one translation unit with
:func:`energympc.solvers.codegen.compile_shared` (cached by a hash of the source) and the
library's own flags (:data:`energympc.solvers.library.LIBRARY_FLAGS`). The QP, in delta form
(header of ``energympc_riccati.h``)::

    min  sum_k 1/2 z_k' H_k z_k + g_k' z_k + 1/2 x_N' HN x_N + gN' x_N + slack costs
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,  x_0 = x0,
         xlo_k <= x_k <= xhi_k (k = 1..N),  ulo_k <= u_k <= uhi_k,
         rlo_kr <= C_kr' z_k <= rhi_kr (node N: x part),  clo_c <= Cc_c' w <= chi_c,

with z_k = (x_k, u_k), w = (z_0, ..., z_{N-1}, x_N); a side violated by s costs l1 s + 1/2 l2 s^2
(l1 = inf: hard); a bound of +-inf (or |value| >= 1e8) is absent.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..ocp.config import NO_LIMIT
from . import codegen
from .library import LIBRARY_FLAGS

STATUS = {0: "ok", 2: "infeasible", 3: "nonfinite", 4: "factorization", 6: "max_iter"}
OK, INFEASIBLE, NONFINITE, FACTORIZATION, MAX_ITER = 0, 2, 3, 4, 6
NINFO = 7
_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)
_DATA = ("A", "B", "b", "H", "g", "HN", "gN", "x0", "xlo", "xhi", "ulo", "uhi",
         "C", "rlo", "rhi", "rl1", "rl2", "Cc", "clo", "chi", "cl1", "cl2")  # fmt: skip


class _Data(ctypes.Structure):
    _fields_ = [(f, _DP) for f in _DATA]


class _Opts(ctypes.Structure):
    _fields_ = [("max_iter", ctypes.c_int), ("max_dual_iter", ctypes.c_int),
                ("tol", ctypes.c_double), ("reg", ctypes.c_double)]  # fmt: skip


class _Sol(ctypes.Structure):
    _fields_ = [("dw", _DP), ("lam", _DP), ("slack", _DP), ("act", _IP)]


@dataclass
class QP:
    """One OCP-QP in the layout of ``energympc_riccati.h`` (row-major numpy arrays).

    Shapes: A (N, nx, nx), B (N, nx, nu), b (N, nx), H (N, nz, nz), g (N, nz), HN (nx, nx),
    gN (nx), x0 (nx), xlo/xhi (N+1, nx) (node 0 ignored), ulo/uhi (N, nu), C (N+1, QR, nz)
    (node N: the first nx entries), rlo/rhi/rl1/rl2 (N+1, QR), Cc (QC, N nz + nx),
    clo/chi/cl1/cl2 (QC)."""

    A: np.ndarray
    B: np.ndarray
    b: np.ndarray
    H: np.ndarray
    g: np.ndarray
    HN: np.ndarray
    gN: np.ndarray
    x0: np.ndarray
    xlo: np.ndarray
    xhi: np.ndarray
    ulo: np.ndarray
    uhi: np.ndarray
    C: np.ndarray
    rlo: np.ndarray
    rhi: np.ndarray
    rl1: np.ndarray
    rl2: np.ndarray
    Cc: np.ndarray
    clo: np.ndarray
    chi: np.ndarray
    cl1: np.ndarray
    cl2: np.ndarray

    @property
    def sizes(self) -> tuple[int, int, int, int, int]:
        """(N, nx, nu, QR, QC)."""
        N, nx, nu = self.B.shape
        return N, nx, nu, self.C.shape[1], self.Cc.shape[0]

    @property
    def nw(self) -> int:
        N, nx, nu, _, _ = self.sizes
        return N * (nx + nu) + nx


@dataclass
class Result:
    """dw (N nz + nx), lam and slack (one entry per candidate side, ``row_index``), the input
    active set act (N nu: -1 lower, 0 free, +1 upper), status (``STATUS``) and info[7]:
    iterations, dual iterations, rows active, max |dynamics multiplier|, objective (with the
    slack costs), max slack, factorisations."""

    dw: np.ndarray
    lam: np.ndarray
    slack: np.ndarray
    act: np.ndarray
    status: int
    info: np.ndarray

    @property
    def objective(self) -> float:
        return float(self.info[4])


def c_source(N: int, nx: int, nu: int, qr: int, qc: int, na_max: int | None = None) -> str:
    """energympc_dims.h + energympc_riccati.h + riccati.c for these sizes, one translation
    unit."""
    d = resources.files("energympc") / "solvers"
    dims = [f"#define EMS_N {N}", f"#define EMS_NX {nx}", f"#define EMS_NU {nu}",
            f"#define EMS_QR {qr}", f"#define EMS_QC {qc}",
            f"#define EMS_NO_LIMIT {NO_LIMIT!r}"]  # fmt: skip
    if na_max is not None:
        dims.append(f"#define EMS_NA_MAX {na_max}")
    header = (d / "energympc_riccati.h").read_text().replace('#include "energympc_dims.h"', "")
    body = (d / "riccati.c").read_text().replace('#include "energympc_riccati.h"', header, 1)
    return "\n".join(dims) + "\n" + body


_LIBS: dict[tuple, ctypes.CDLL] = {}


def library(N: int, nx: int, nu: int, qr: int, qc: int, na_max: int | None = None):
    """The compiled riccati.c of these sizes (built once per source hash, loaded once)."""
    key = (N, nx, nu, qr, qc, na_max)
    lib = _LIBS.get(key)
    if lib is None:
        name = f"emsr_N{N}_nx{nx}_nu{nu}_r{qr}_c{qc}"
        so = codegen.compile_shared(c_source(*key), name, LIBRARY_FLAGS)
        if so is None:
            raise RuntimeError("energympc: riccati_qp needs a C compiler (gcc)")
        lib = ctypes.CDLL(str(so))
        lib.emsr_size.restype = ctypes.c_size_t
        lib.emsr_init.argtypes, lib.emsr_init.restype = [ctypes.c_void_p], ctypes.c_void_p
        lib.emsr_solve.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Data),
                                   ctypes.POINTER(_Opts), ctypes.POINTER(_Sol), _DP]  # fmt: skip
        lib.emsr_row_index.argtypes = [ctypes.c_int] * 4
        _LIBS[key] = lib
    return lib


def _flat(qp: QP) -> dict[str, np.ndarray]:
    """The arrays in the header's memory layout (column-major blocks A, B, H, HN)."""
    out = {}
    for f in _DATA:
        v = np.asarray(getattr(qp, f), dtype=float)
        if f in ("A", "B", "H"):
            v = v.transpose(0, 2, 1)
        elif f == "HN":
            v = v.T
        out[f] = np.ascontiguousarray(v).ravel()
    return out


class Solver:
    """riccati.c for one set of sizes, with its memory (reused across solves)."""

    def __init__(self, N: int, nx: int, nu: int, qr: int, qc: int, na_max: int | None = None):
        self.sizes = (N, nx, nu, qr, qc)
        self.lib = library(N, nx, nu, qr, qc, na_max)
        self._buf = np.zeros((self.lib.emsr_size() + 7) // 8 + 1)
        self.mem = self.lib.emsr_init(self._buf.ctypes.data)
        self.n_cand = 2 * N * nx + 2 * (N + 1) * qr + 2 * qc + 2 * N * nu
        self.na_max = na_max if na_max is not None else N * nu + 2 * N + 16

    def row_index(self, kind: int, k: int, i: int, side: int) -> int:
        """Candidate index (energympc_riccati.h): kind 0 state bound, 1 stage row, 2 coupling
        row, 3 input bound; side 0 upper, 1 lower."""
        return int(self.lib.emsr_row_index(kind, k, i, side))

    def solve(self, qp: QP, *, max_iter: int = 100, max_dual_iter: int | None = None,
              tol: float = 1e-9, reg: float = 1e-12, act=None, lam=None) -> Result:  # fmt: skip
        """Solve ``qp`` (sizes must match); ``act``/``lam`` warm start (default cold)."""
        if qp.sizes != self.sizes:
            raise ValueError(f"riccati_qp: QP sizes {qp.sizes} != solver sizes {self.sizes}")
        N, nx, nu, _, _ = self.sizes
        arrays = _flat(qp)  # kept alive for the call
        data = _Data(**{f: a.ctypes.data_as(_DP) for f, a in arrays.items()})
        mdi = 4 * self.na_max if max_dual_iter is None else max_dual_iter
        opts = _Opts(int(max_iter), int(mdi), float(tol), float(reg))
        dw = np.zeros(qp.nw)
        lam_a = np.zeros(self.n_cand) if lam is None else np.array(lam, dtype=float)
        slack = np.zeros(self.n_cand)
        act_a = np.zeros(N * nu, np.int32) if act is None else np.array(act, dtype=np.int32)
        info = np.full(NINFO, np.nan)
        sol = _Sol(dw.ctypes.data_as(_DP), lam_a.ctypes.data_as(_DP),
                   slack.ctypes.data_as(_DP), act_a.ctypes.data_as(_IP))  # fmt: skip
        st = self.lib.emsr_solve(self.mem, ctypes.byref(data), ctypes.byref(opts),
                                 ctypes.byref(sol), info.ctypes.data_as(_DP))  # fmt: skip
        return Result(dw, lam_a, slack, act_a.reshape(N, nu), int(st), info)

    def timed_call(self, qp: QP, *, tol: float = 1e-9, reg: float = 1e-12):
        """A zero-argument function making one cold ``emsr_solve`` on ``qp`` with every buffer
        in place (the warm start reset each call): the C call alone, for benchmarks."""
        N, nx, nu, _, _ = self.sizes
        arrays = _flat(qp)
        data = _Data(**{f: a.ctypes.data_as(_DP) for f, a in arrays.items()})
        opts = _Opts(100, 4 * self.na_max, float(tol), float(reg))
        dw, lam, slack = np.zeros(qp.nw), np.zeros(self.n_cand), np.zeros(self.n_cand)
        act, info = np.zeros(N * nu, np.int32), np.zeros(NINFO)
        sol = _Sol(dw.ctypes.data_as(_DP), lam.ctypes.data_as(_DP),
                   slack.ctypes.data_as(_DP), act.ctypes.data_as(_IP))  # fmt: skip
        args = (self.mem, ctypes.byref(data), ctypes.byref(opts), ctypes.byref(sol),
                info.ctypes.data_as(_DP))  # fmt: skip
        f = self.lib.emsr_solve

        def call() -> int:
            lam[:] = 0.0
            act[:] = 0
            return f(*args)

        call.keep = (arrays, data, opts, sol, dw, slack, info)  # alive as long as the function
        return call


_SOLVERS: dict[tuple, Solver] = {}


def solver_for(qp: QP, na_max: int | None = None) -> Solver:
    """The (cached) :class:`Solver` of ``qp``'s sizes."""
    key = (*qp.sizes, na_max)
    s = _SOLVERS.get(key)
    if s is None:
        s = _SOLVERS[key] = Solver(*qp.sizes, na_max=na_max)
    return s


def solve(qp: QP, **options) -> Result:
    """riccati.c on ``qp`` (options of :meth:`Solver.solve`)."""
    return solver_for(qp).solve(qp, **options)

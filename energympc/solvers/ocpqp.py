"""Python side of the general OCP-QP solver ``ocpqp.c``: a plain-data description of the QP
(:class:`OCPQP`), the ctypes binding (compiled with
:func:`energympc.solvers.codegen.compile_shared`, cached by hash of the source) and
:func:`solve`.

The QP (stage k = 0..N, z_k = [x_k; u_k]; see ``ocpqp.h``)::

    min  sum_k 1/2 z_k' H_k z_k + g_k' z_k + 1/2 x_N' HN x_N + gN' x_N
         + sum_soft zl sl + 1/2 Zl sl^2 + zu su + 1/2 Zu su^2
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,  x_0 = x0,
         lbx_k <= x_k[idxbx_k] <= ubx_k,  lbu_k <= u_k[idxbu_k] <= ubu_k,
         lg_k <= C_k x_k + D_k u_k <= ug_k,  lc <= Cc w <= uc  (w = [x_0; u_0; ...; x_N]),
    soft rows: lo - sl <= row <= hi + su, sl, su >= 0.

Flat row numbering (``soft`` and the row multipliers use it): stage 0 [state bounds, input
bounds, general rows], ..., stage N [state bounds, general rows], then the coupling rows.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from . import codegen

STATUS = {0: "ok", 1: "max_iter", 2: "infeasible", 3: "nonfinite",
          4: "factorization_failure", 5: "bad_dims"}  # fmt: skip
_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


class _Dims(ctypes.Structure):
    _fields_ = [("N", ctypes.c_int), ("nx", ctypes.c_int), ("nu", ctypes.c_int),
                ("nbx", _IP), ("nbu", _IP), ("ng", _IP), ("ncpl", ctypes.c_int),
                ("nsoft", ctypes.c_int)]  # fmt: skip


_DATA_FIELDS = ["A", "B", "b", "H", "g", "x0", "idxbx", "lbx", "ubx", "idxbu", "lbu", "ubu",
                "C", "D", "lg", "ug", "Cc", "lc", "uc", "idxs", "zl", "zu", "Zl", "Zu"]  # fmt: skip
_INT_FIELDS = {"idxbx", "idxbu", "idxs"}


class _Data(ctypes.Structure):
    _fields_ = [(f, _IP if f in _INT_FIELDS else _DP) for f in _DATA_FIELDS]


class _Opts(ctypes.Structure):
    _fields_ = [("max_iter", ctypes.c_int), ("tol_stat", ctypes.c_double),
                ("tol_eq", ctypes.c_double), ("tol_ineq", ctypes.c_double),
                ("tol_comp", ctypes.c_double), ("reg", ctypes.c_double),
                ("reg_retry", ctypes.c_double), ("warm_start", ctypes.c_int)]  # fmt: skip


class _Sol(ctypes.Structure):
    _fields_ = [("x", _DP), ("u", _DP), ("pi", _DP), ("lam_lo", _DP), ("lam_up", _DP),
                ("sl", _DP), ("su", _DP), ("iter", ctypes.c_int), ("retried", ctypes.c_int),
                ("obj", ctypes.c_double), ("res_stat", ctypes.c_double),
                ("res_eq", ctypes.c_double), ("res_ineq", ctypes.c_double),
                ("res_comp", ctypes.c_double), ("mu", ctypes.c_double)]  # fmt: skip


class _Solver(ctypes.Structure):
    _fields_ = [(f, ctypes.c_int) for f in ("N", "nx", "nu", "nz", "nv", "nrows", "ncpl", "nsoft")]
    _fields_ += [("ws", ctypes.c_void_p)]


def c_source() -> str:
    """ocpqp.h + ocpqp.c as one translation unit (what compile_shared builds)."""
    d = resources.files("energympc") / "solvers"
    header = (d / "ocpqp.h").read_text()
    return (d / "ocpqp.c").read_text().replace('#include "ocpqp.h"', header, 1)


_LIB = None


def library() -> ctypes.CDLL:
    global _LIB
    if _LIB is None:
        so = codegen.compile_shared(c_source(), "ems_ocpqp", ("-O3", "-march=native", "-fPIC",
                                                              "-shared", "-std=c99"))  # fmt: skip
        if so is None:
            raise RuntimeError("energympc: the OCP-QP solver needs a C compiler (gcc)")
        lib = ctypes.CDLL(str(so))
        lib.ocpqp_workspace_size.argtypes = [ctypes.POINTER(_Dims)]
        lib.ocpqp_workspace_size.restype = ctypes.c_size_t
        lib.ocpqp_init.argtypes = [ctypes.POINTER(_Solver), ctypes.POINTER(_Dims),
                                   ctypes.c_void_p, ctypes.c_size_t]  # fmt: skip
        lib.ocpqp_solve.argtypes = [ctypes.POINTER(_Solver), ctypes.POINTER(_Data),
                                    ctypes.POINTER(_Opts), ctypes.POINTER(_Sol)]  # fmt: skip
        lib.ocpqp_default_opts.argtypes = [ctypes.POINTER(_Opts)]
        _LIB = lib
    return _LIB


@dataclass
class OCPQP:
    """Plain-data OCP-QP. Stage arrays are (N, ...); per-stage constraint data are lists of
    length N+1 (bounds on inputs and D: length N). Missing constraints = empty arrays."""

    A: np.ndarray  # (N, nx, nx)
    B: np.ndarray  # (N, nx, nu)
    b: np.ndarray  # (N, nx)
    H: np.ndarray  # (N, nz, nz) over [x; u]
    g: np.ndarray  # (N, nz)
    HN: np.ndarray  # (nx, nx)
    gN: np.ndarray  # (nx,)
    x0: np.ndarray  # (nx,)
    idxbx: list = field(default_factory=list)  # N+1 int arrays
    lbx: list = field(default_factory=list)
    ubx: list = field(default_factory=list)
    idxbu: list = field(default_factory=list)  # N int arrays
    lbu: list = field(default_factory=list)
    ubu: list = field(default_factory=list)
    C: list = field(default_factory=list)  # N+1 arrays (ng_k, nx)
    D: list = field(default_factory=list)  # N arrays (ng_k, nu)
    lg: list = field(default_factory=list)
    ug: list = field(default_factory=list)
    Cc: np.ndarray | None = None  # (ncpl, nv)
    lc: np.ndarray | None = None
    uc: np.ndarray | None = None
    soft: np.ndarray | None = None  # flat row indices
    zl: np.ndarray | None = None  # L1 weights, lower side
    zu: np.ndarray | None = None
    Zl: np.ndarray | None = None  # L2 weights
    Zu: np.ndarray | None = None

    def __post_init__(self):
        N, nx, nu = self.N, self.nx, self.nu
        e = np.zeros(0)
        ei = np.zeros(0, dtype=np.int32)
        for name, n, width in (("idxbx", N + 1, None), ("idxbu", N, None), ("C", N + 1, nx),
                               ("D", N, nu)):  # fmt: skip
            lst = getattr(self, name)
            if not lst:
                setattr(self, name, [ei if width is None else np.zeros((0, width))] * n)
        for name, ref in (("lbx", "idxbx"), ("ubx", "idxbx"), ("lbu", "idxbu"),
                          ("ubu", "idxbu"), ("lg", "C"), ("ug", "C")):  # fmt: skip
            if not getattr(self, name):
                setattr(self, name, [e] * len(getattr(self, ref)))
        if len(self.D) < N:  # stages without general rows
            self.D = list(self.D) + [np.zeros((len(self.C[k]), nu)) for k in range(len(self.D), N)]

    @property
    def N(self) -> int:
        return int(np.shape(self.A)[0])

    @property
    def nx(self) -> int:
        return int(np.shape(self.A)[1])

    @property
    def nu(self) -> int:
        return int(np.shape(self.B)[2])

    @property
    def nv(self) -> int:
        return self.N * (self.nx + self.nu) + self.nx

    @property
    def ncpl(self) -> int:
        return 0 if self.Cc is None else int(np.shape(self.Cc)[0])

    def stage_rows(self, k: int) -> tuple[int, int, int]:
        """(nbx, nbu, ng) of stage k."""
        nbu = len(self.idxbu[k]) if k < self.N else 0
        return len(self.idxbx[k]), nbu, len(self.C[k])

    def row_offset(self, k: int) -> int:
        """Flat index of the first row of stage k (k = N+1: the first coupling row)."""
        return int(sum(sum(self.stage_rows(j)) for j in range(k)))

    @property
    def nrows(self) -> int:
        return self.row_offset(self.N + 1) + self.ncpl


@dataclass
class Result:
    status: str
    status_code: int
    x: np.ndarray  # (N+1, nx)
    u: np.ndarray  # (N, nu)
    slacks: dict  # {"lower": (nsoft,), "upper": (nsoft,)}, in the order of qp.soft
    multipliers: dict  # {"dynamics": (N, nx), "lower": (nrows,), "upper": (nrows,)}
    iterations: int
    objective: float
    retried: bool
    residuals: dict


def _c(a, dtype=np.float64):
    return np.ascontiguousarray(np.asarray(a, dtype=dtype))


class Solver:
    """One workspace for one QP structure (sizes and constraint counts); ``solve`` may be
    called repeatedly (``warm_start=True`` starts from the previous result)."""

    def __init__(self, qp: OCPQP):
        self.lib = library()
        N = qp.N
        self.key = self._structure(qp)
        nb = [qp.stage_rows(k) for k in range(N + 1)]
        self._counts = [np.array([r[i] for r in nb], dtype=np.int32) for i in range(3)]
        nsoft = 0 if qp.soft is None else len(qp.soft)
        self.dims = _Dims(N, qp.nx, qp.nu, *(c.ctypes.data_as(_IP) for c in self._counts),
                          qp.ncpl, nsoft)  # fmt: skip
        size = self.lib.ocpqp_workspace_size(ctypes.byref(self.dims))
        if size == 0:
            raise ValueError("ocpqp: inconsistent dimensions")
        self.work = np.zeros(size + 16, dtype=np.uint8)
        self.solver = _Solver()
        wp = self.work.ctypes.data_as(ctypes.c_void_p)
        rc = self.lib.ocpqp_init(ctypes.byref(self.solver), ctypes.byref(self.dims), wp,
                                 self.work.nbytes)  # fmt: skip
        if rc != 0:
            raise ValueError("ocpqp: init failed (dimensions)")
        nr = self.solver.nrows
        self.out = {"x": np.zeros((N + 1) * qp.nx), "u": np.zeros(N * qp.nu),
                    "pi": np.zeros(N * qp.nx), "lam_lo": np.zeros(max(nr, 1)),
                    "lam_up": np.zeros(max(nr, 1)), "sl": np.zeros(max(nsoft, 1)),
                    "su": np.zeros(max(nsoft, 1))}  # fmt: skip
        self.sol = _Sol(*(self.out[k].ctypes.data_as(_DP) for k in
                          ("x", "u", "pi", "lam_lo", "lam_up", "sl", "su")))  # fmt: skip
        self.opts = _Opts()
        self.lib.ocpqp_default_opts(ctypes.byref(self.opts))

    @staticmethod
    def _structure(qp: OCPQP):
        nsoft = 0 if qp.soft is None else len(qp.soft)
        return (qp.N, qp.nx, qp.nu, tuple(qp.stage_rows(k) for k in range(qp.N + 1)), qp.ncpl,
                nsoft)  # fmt: skip

    def pack(self, qp: OCPQP) -> _Data:
        """The C data struct pointing at contiguous copies of qp's arrays (kept alive here)."""
        if self._structure(qp) != self.key:
            raise ValueError("ocpqp: this QP's structure differs from the solver's")
        N, nx, nu = qp.N, qp.nx, qp.nu
        cat = np.concatenate
        ri = [np.asarray(i, dtype=np.int32) for i in qp.idxbx]
        H = cat([_c(qp.H).transpose(0, 2, 1).ravel(), _c(qp.HN).T.ravel()])
        arr = {
            "A": _c(qp.A).transpose(0, 2, 1).ravel(), "B": _c(qp.B).transpose(0, 2, 1).ravel(),
            "b": _c(qp.b).ravel(), "H": H, "g": cat([_c(qp.g).ravel(), _c(qp.gN)]),
            "x0": _c(qp.x0),
            "idxbx": cat(ri + [np.zeros(0, np.int32)]).astype(np.int32),
            "lbx": cat([np.ravel(a) for a in qp.lbx] + [np.zeros(0)]),
            "ubx": cat([np.ravel(a) for a in qp.ubx] + [np.zeros(0)]),
            "idxbu": cat([np.asarray(i, dtype=np.int32) for i in qp.idxbu]
                         + [np.zeros(0, np.int32)]).astype(np.int32),
            "lbu": cat([np.ravel(a) for a in qp.lbu] + [np.zeros(0)]),
            "ubu": cat([np.ravel(a) for a in qp.ubu] + [np.zeros(0)]),
            "C": cat([np.asarray(c, float).reshape(-1, nx).T.ravel() for c in qp.C]
                     + [np.zeros(0)]),
            "D": cat([np.asarray(c, float).reshape(-1, nu).T.ravel() for c in qp.D[:N]]
                     + [np.zeros(0)]),
            "lg": cat([np.ravel(a) for a in qp.lg] + [np.zeros(0)]),
            "ug": cat([np.ravel(a) for a in qp.ug] + [np.zeros(0)]),
        }  # fmt: skip
        if qp.ncpl:
            arr["Cc"] = _c(qp.Cc).reshape(qp.ncpl, qp.nv).ravel()
            arr["lc"], arr["uc"] = _c(qp.lc), _c(qp.uc)
        if qp.soft is not None and len(qp.soft):
            arr["idxs"] = _c(qp.soft, np.int32)
            for k in ("zl", "zu", "Zl", "Zu"):
                v = getattr(qp, k)
                arr[k] = _c(np.zeros(len(qp.soft)) if v is None else v)
        self._keep = {k: (_c(v, np.int32) if k in _INT_FIELDS else _c(v)) for k, v in arr.items()}
        data = _Data()
        for k, v in self._keep.items():
            if v.size:
                setattr(data, k, v.ctypes.data_as(_IP if k in _INT_FIELDS else _DP))
        return data

    def solve(self, qp: OCPQP, *, max_iter=None, tol=None, reg=None, reg_retry=None,
              warm_start=False) -> Result:  # fmt: skip
        data = self.pack(qp)
        o = self.opts
        if max_iter is not None:
            o.max_iter = int(max_iter)
        if tol is not None:
            o.tol_stat = o.tol_eq = o.tol_ineq = float(tol)
            o.tol_comp = float(tol)
        if reg is not None:
            o.reg = float(reg)
        if reg_retry is not None:
            o.reg_retry = float(reg_retry)
        o.warm_start = int(bool(warm_start))
        code = self.lib.ocpqp_solve(ctypes.byref(self.solver), ctypes.byref(data),
                                    ctypes.byref(o), ctypes.byref(self.sol))  # fmt: skip
        N, nx, nu, nr = qp.N, qp.nx, qp.nu, self.solver.nrows
        ns = self.solver.nsoft
        s = self.sol
        return Result(
            status=STATUS.get(code, f"unknown({code})"), status_code=int(code),
            x=self.out["x"].reshape(N + 1, nx).copy(), u=self.out["u"].reshape(N, nu).copy(),
            slacks={"lower": self.out["sl"][:ns].copy(), "upper": self.out["su"][:ns].copy()},
            multipliers={"dynamics": self.out["pi"].reshape(N, nx).copy(),
                         "lower": self.out["lam_lo"][:nr].copy(),
                         "upper": self.out["lam_up"][:nr].copy()},
            iterations=int(s.iter), objective=float(s.obj), retried=bool(s.retried),
            residuals={"stat": s.res_stat, "eq": s.res_eq, "ineq": s.res_ineq,
                       "comp": s.res_comp, "mu": s.mu},
        )  # fmt: skip


def solve(qp: OCPQP, **kw) -> Result:
    """Solve ``qp`` (a fresh workspace; keep a :class:`Solver` to re-solve the same structure).
    Keywords: max_iter, tol, reg, reg_retry (see ocpqp.h)."""
    return Solver(qp).solve(qp, **kw)

"""DAQP's C solver called from compiled code: its structs and one compiled cold solve.

The ``daqp`` wheel's extension module exports DAQP's C functions. :func:`quadprog` calls
``daqp_quadprog`` (set up, solve, free: the cold solve ``daqp.solve`` makes without a warm
start) from numba, so a caller that is itself compiled (a closed loop) pays no Python call per
solve. The compiled code calls the symbol by name, resolved when the code is loaded (the
library's address changes between processes), so the kernels stay disk-cacheable. The struct
layouts are
DAQP 0.11's C interface (``types.h``, ``api.h``); :func:`check_layout` verifies them against the
installed library before the first use, and refuses a library they do not fit.
"""

from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass

import daqp
import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types

__all__ = ["PROBLEM_DTYPE", "SETTINGS_DTYPE", "RESULT_DTYPE", "DAQPLayoutError", "CFunctions",
           "c_functions", "check_layout", "settings_struct", "CompiledQP", "quadprog"]

#: ``DAQPProblem``: ``blower <= [I; A] x <= bupper`` with the first ``ms`` rows simple bounds.
PROBLEM_DTYPE = np.dtype([("n", np.int32), ("m", np.int32), ("ms", np.int32), ("H", np.uintp),
                          ("f", np.uintp), ("A", np.uintp), ("bupper", np.uintp),
                          ("blower", np.uintp), ("sense", np.uintp), ("break_points", np.uintp),
                          ("nh", np.int32), ("problem_type", np.int32)], align=True)
#: ``DAQPSettings``, in its C order.
SETTINGS_DTYPE = np.dtype([("primal_tol", "f8"), ("dual_tol", "f8"), ("zero_tol", "f8"),
                           ("pivot_tol", "f8"), ("progress_tol", "f8"), ("cycle_tol", "i4"),
                           ("iter_limit", "i4"), ("fval_bound", "f8"), ("eps_prox", "f8"),
                           ("eta_prox", "f8"), ("rho_soft", "f8"), ("rel_subopt", "f8"),
                           ("abs_subopt", "f8"), ("sing_tol", "f8"), ("refactor_tol", "f8"),
                           ("time_limit", "f8"), ("w_soft", "f8"), ("eq_reduction", "i4"),
                           ("presolve", "i4")], align=True)
#: ``DAQPResult``.
RESULT_DTYPE = np.dtype([("x", np.uintp), ("lam", np.uintp), ("fval", "f8"), ("soft_slack", "f8"),
                         ("exitflag", "i4"), ("iter", "i4"), ("nodes", "i4"),
                         ("solve_time", "f8"), ("setup_time", "f8")], align=True)

# Word indices into a result struct read as int32 / float64 (offsets of RESULT_DTYPE).
_EXITFLAG = RESULT_DTYPE.fields["exitflag"][1] // 4
_ITER = RESULT_DTYPE.fields["iter"][1] // 4
_SOLVE_TIME = RESULT_DTYPE.fields["solve_time"][1] // 8
_SETUP_TIME = RESULT_DTYPE.fields["setup_time"][1] // 8

#: What ``daqp_default_settings`` writes in DAQP 0.11 (``constants.h``): the layout check reads
#: these back through :data:`SETTINGS_DTYPE`.
DEFAULTS = {"primal_tol": 1e-6, "dual_tol": 1e-12, "zero_tol": 1e-11, "pivot_tol": 1e-8,
            "progress_tol": 1e-14, "cycle_tol": 10, "iter_limit": 10_000, "fval_bound": 1e30,
            "eps_prox": -1e-6, "eta_prox": -1.0, "rho_soft": 1e-6, "rel_subopt": 0.0,
            "abs_subopt": 0.0, "sing_tol": 3.7e-11, "refactor_tol": 1e-9, "time_limit": 0.0,
            "w_soft": 0.0, "eq_reduction": 0, "presolve": 1}


class DAQPLayoutError(RuntimeError):
    """The installed DAQP does not fit the struct layouts of this module."""


@dataclass(frozen=True)
class CFunctions:
    """The DAQP C functions, as ctypes objects whose pointer arguments are addresses."""

    quadprog: object
    default_settings: object


@functools.lru_cache(maxsize=1)
def c_functions() -> CFunctions:
    """DAQP's ``daqp_quadprog`` and ``daqp_default_settings`` from the installed wheel's
    extension module (the library ``import daqp`` loaded)."""
    lib = ctypes.CDLL(daqp.__file__)
    addr = ctypes.c_size_t  # a pointer argument, passed as its address (same ABI register)
    qp = lib.daqp_quadprog
    qp.argtypes, qp.restype = (addr, addr, addr), None
    ds = lib.daqp_default_settings
    ds.argtypes, ds.restype = (addr,), None
    return CFunctions(qp, ds)


def settings_struct(items=()) -> np.ndarray:
    """A ``DAQPSettings`` struct: DAQP's defaults, then ``items`` ((name, value) pairs).

    Raises
    ------
    ValueError
        A name that is not a DAQP setting.
    """
    check_layout()
    s = np.zeros(1, SETTINGS_DTYPE)
    c_functions().default_settings(s.ctypes.data)
    for name, value in items:
        if name not in SETTINGS_DTYPE.names:
            raise ValueError(f"unknown DAQP setting {name!r}; DAQP's are {list(SETTINGS_DTYPE.names)}")
        s[0][name] = value
    return s


llvm.add_symbol("daqp_quadprog", ctypes.cast(c_functions().quadprog, ctypes.c_void_p).value)
# pointers passed as their addresses (the same register as a pointer in the C ABI)
_daqp_quadprog = types.ExternalFunction("daqp_quadprog", types.void(types.uintp, types.uintp, types.uintp))


@numba.njit(cache=True, nogil=True)
def quadprog(problem_addr, settings_addr, result_addr, result_i4, result_f8):  # pragma: no cover
    """``daqp_quadprog(result, problem, settings)``: (exit flag, iterations, solve time [s],
    setup time [s]), read from the result struct (``result_i4``/``result_f8``: its words)."""
    _daqp_quadprog(result_addr, problem_addr, settings_addr)
    return (result_i4[_EXITFLAG], result_i4[_ITER], result_f8[_SOLVE_TIME],
            result_f8[_SETUP_TIME])


class CompiledQP:
    """The data and structs of one DAQP problem, held for compiled solves.

    ``blower <= [I; A] x <= bupper`` (the first ``n`` rows the simple bounds), ``sense`` per
    row. The arrays are owned here and the structs point into them: change ``f``, ``bupper``,
    ``blower`` in place (never rebind them), then :meth:`solve`, or pass :attr:`args` to
    :func:`quadprog` from compiled code. The answer is in ``x`` and ``lam``.
    """

    def __init__(self, H, f, A, bupper, blower, sense, settings: np.ndarray):
        self.H = np.ascontiguousarray(H, dtype=np.float64)
        self.f = np.array(f, dtype=np.float64)
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.bupper = np.array(bupper, dtype=np.float64)
        self.blower = np.array(blower, dtype=np.float64)
        self.sense = np.array(sense, dtype=np.intc)
        n, m = self.H.shape[0], self.bupper.shape[0]
        if (self.H.shape != (n, n) or self.f.shape != (n,) or self.A.shape != (m - n, n)
                or self.blower.shape != (m,) or self.sense.shape != (m,) or m < n):
            raise ValueError(f"CompiledQP: inconsistent sizes H {self.H.shape}, f {self.f.shape}, "
                             f"A {self.A.shape}, bounds {self.bupper.shape}/{self.blower.shape}, "
                             f"sense {self.sense.shape}")
        if settings.dtype != SETTINGS_DTYPE or settings.shape != (1,):
            raise ValueError("CompiledQP: settings must be one settings_struct()")
        self.settings = settings
        self.x = np.zeros(n)
        self.lam = np.zeros(m)
        self.problem = np.zeros(1, PROBLEM_DTYPE)
        p = self.problem[0]
        p["n"], p["m"], p["ms"] = n, m, n
        p["H"], p["f"], p["A"] = self.H.ctypes.data, self.f.ctypes.data, self.A.ctypes.data if m > n else 0
        p["bupper"], p["blower"] = self.bupper.ctypes.data, self.blower.ctypes.data
        p["sense"] = self.sense.ctypes.data
        self.result = np.zeros(1, RESULT_DTYPE)
        self.result[0]["x"], self.result[0]["lam"] = self.x.ctypes.data, self.lam.ctypes.data
        words = self.result.view(np.uint8)
        self.result_i4, self.result_f8 = words.view(np.int32), words.view(np.float64)
        self._addresses = (self.result.ctypes.data, self.problem.ctypes.data, self.settings.ctypes.data)

    @property
    def args(self) -> tuple:
        """The arguments of :func:`quadprog` for this problem."""
        res, prob, sett = self._addresses
        return (prob, sett, res, self.result_i4, self.result_f8)

    def solve(self) -> tuple[int, int, float, float]:
        """One cold solve from Python (a ctypes call; :func:`quadprog` is the compiled code's):
        (exit flag, iterations, solve time [s], setup time [s])."""
        c_functions().quadprog(*self._addresses)
        r_i4, r_f8 = self.result_i4, self.result_f8
        return int(r_i4[_EXITFLAG]), int(r_i4[_ITER]), float(r_f8[_SOLVE_TIME]), float(r_f8[_SETUP_TIME])


@functools.lru_cache(maxsize=1)
def check_layout() -> str:
    """Check the struct layouts against the installed DAQP once; returns its version.

    ``daqp_default_settings`` writes into a buffer four times the expected size, and what it
    wrote must read back as :data:`DEFAULTS` with nothing beyond the struct; then one QP with
    active bounds and rows is solved here and by ``daqp.solve`` and must agree bit for bit (x,
    multipliers, exit flag), with the inputs left as they were.

    Raises
    ------
    DAQPLayoutError
        The installed DAQP does not fit (another version's structs).
    """
    from importlib.metadata import version

    ver = version("daqp")
    buf = np.zeros(4 * SETTINGS_DTYPE.itemsize, np.uint8)
    c_functions().default_settings(buf.ctypes.data)
    got = buf[:SETTINGS_DTYPE.itemsize].view(SETTINGS_DTYPE)[0]
    wrong = [k for k, v in DEFAULTS.items() if got[k] != v]
    if wrong or buf[SETTINGS_DTYPE.itemsize:].any():
        raise DAQPLayoutError(f"daqp {ver}: its DAQPSettings do not read as DAQP 0.11's "
                              f"(fields {wrong or 'beyond the struct'} differ); the compiled "
                              "DAQP calls need DAQP 0.11's C structs")
    settings = np.zeros(1, SETTINGS_DTYPE)
    c_functions().default_settings(settings.ctypes.data)
    H = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    f = np.array([-8.0, 3.0, -2.0])
    A = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]])
    bu = np.array([1.0, 1.0, 0.5, 1.2, 0.4])
    bl = np.array([-1.0, -1.0, -1e30, -1e30, -0.4])
    sense = np.zeros(5, np.intc)
    q = CompiledQP(H, f, A, bu, bl, sense, settings)
    flag, _, _, _ = q.solve()
    x, _, flag_ref, info = daqp.solve(H.copy(), f.copy(), A.copy(), bu.copy(), bl.copy(), sense.copy())
    same = (flag == flag_ref == 1 and np.array_equal(q.x, x) and np.array_equal(q.lam, info["lam"])
            and np.array_equal(q.bupper, bu) and np.array_equal(q.blower, bl)
            and not q.sense.any() and np.count_nonzero(q.lam) >= 2)
    if not same:
        raise DAQPLayoutError(f"daqp {ver}: daqp_quadprog through these structs answers "
                              f"otherwise than daqp.solve (exit flags {flag}, {flag_ref})")
    return ver

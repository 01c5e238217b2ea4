"""The loaded model: the registry's functions, called from Python, as typed methods.

Compiled functions are called through ctypes on CasADi's generated C API, with the
argument pointers, output buffers and work arrays allocated once per function; the
outputs come back as dense numpy arrays.  The fallback runs the same functions,
deserialized from their ``.casadi`` files, in CasADi's virtual machine.

Every registry function is a method of ``CompiledModel``: ``model.rhs(x, p)``,
``model.static_jacobian(q, p)`` ... (names, argument order and sizes: the registry,
``autobal/registry.py``; state order and parameter order: ``model.coordinates`` and
``model.parameter_names``).  A function with one output returns an array, with several
a tuple.  The methods are declared here once, and a test checks them against the
registry (names and arguments).
"""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

import numpy as np

from ...artifacts import PARAMETERS, casadi_file
from ...registry import ARGUMENTS, REGISTRY, sizes as registry_sizes
from .cache import ArtifactCorrupt, private_library, read_artifact
from .errors import EnvironmentFailure

_int = ctypes.c_longlong  # casadi_int of the generated code
_real_p = ctypes.POINTER(ctypes.c_double)


def _dense_index(sparsity) -> tuple[int, int, np.ndarray]:
    """(nrow, ncol, flat C-order index of each nonzero) of a compressed-column pattern."""
    nrow, ncol = int(sparsity[0]), int(sparsity[1])
    if int(sparsity[2]) == 1:  # CasADi's compact form of a dense pattern (colind[0] is 0 otherwise)
        return nrow, ncol, np.array([r * ncol + j for j in range(ncol) for r in range(nrow)], dtype=np.int64)
    colind = [int(sparsity[2 + j]) for j in range(ncol + 1)]
    nnz = colind[-1]
    rows = [int(sparsity[2 + ncol + 1 + k]) for k in range(nnz)]
    idx = np.empty(nnz, dtype=np.int64)
    for j in range(ncol):
        for k in range(colind[j], colind[j + 1]):
            idx[k] = rows[k] * ncol + j
    return nrow, ncol, idx


class CFunction:
    """One generated C function, callable with numpy arrays."""

    def __init__(self, lib: ctypes.CDLL, name: str, in_sizes: list[int]):
        self.name = name
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        work = getattr(lib, f"{name}_work")
        #: addresses of <name>, <name>_work and <name>_sparsity_out (CasADi's C API), for C callers
        #: in this process (``direct.py``'s SUNDIALS driver)
        self.addresses = tuple(ctypes.cast(getattr(lib, s), ctypes.c_void_p).value
                               for s in (name, f"{name}_work", f"{name}_sparsity_out"))
        sz = [_int() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sz]):
            raise RuntimeError(f"{name}_work failed")
        n_arg, n_res, n_iw, n_w = (max(1, s.value) for s in sz)
        sp_out = getattr(lib, f"{name}_sparsity_out")
        sp_out.restype = ctypes.POINTER(_int)
        n_out = getattr(lib, f"{name}_n_out")
        n_out.restype = _int
        self._in_sizes = in_sizes
        self._args = (ctypes.c_void_p * n_arg)()
        self._res = (ctypes.c_void_p * n_res)()
        self._iw = (_int * n_iw)()
        self._w = (ctypes.c_double * n_w)()
        self._outs = []
        for i in range(int(n_out())):
            nrow, ncol, idx = _dense_index(sp_out(i))
            buf = np.zeros(len(idx))
            self._res[i] = buf.ctypes.data
            dense = len(idx) == nrow * ncol and np.array_equal(idx, np.arange(nrow * ncol).reshape(nrow, ncol).T.ravel())
            self._outs.append((nrow, ncol, None if dense else idx, buf))

    def bind(self, *inputs):
        """A zero-argument callable that runs only the C function on ``inputs`` (for timing)."""
        keep = [np.ascontiguousarray(a, dtype=float).reshape(-1) for a in inputs]
        for i, arr in enumerate(keep):
            self._args[i] = arr.ctypes.data
        fn, args, res, iw, w = self._fn, self._args, self._res, self._iw, self._w
        return lambda: (keep, fn(args, res, iw, w, 0))[1]

    def __call__(self, *inputs):
        if len(inputs) != len(self._in_sizes):
            raise TypeError(f"{self.name} takes {len(self._in_sizes)} inputs, got {len(inputs)}")
        keep = []
        for i, (a, n) in enumerate(zip(inputs, self._in_sizes)):
            arr = a if (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous) else \
                np.ascontiguousarray(a, dtype=float)
            if arr.size != n:
                raise ValueError(f"{self.name}: input {i} has {arr.size} values, expected {n}")
            keep.append(arr)
            self._args[i] = arr.ctypes.data
        if self._fn(self._args, self._res, self._iw, self._w, 0):
            raise FloatingPointError(f"{self.name} failed")
        out = []
        for nrow, ncol, idx, buf in self._outs:
            if idx is None:  # dense, column-major: no scatter needed
                out.append(buf.copy() if ncol == 1 else buf.reshape(ncol, nrow).T.copy())
                continue
            dense = np.zeros(nrow * ncol)
            dense[idx] = buf
            out.append(dense.reshape(nrow, ncol) if ncol > 1 else dense)
        return out[0] if len(out) == 1 else tuple(out)


class VMFunction:
    """The same function deserialized into CasADi's virtual machine."""

    def __init__(self, fn):
        self.name, self._fn = fn.name(), fn

    def __call__(self, *inputs):
        res = self._fn(*[np.asarray(a, dtype=float).reshape(-1) for a in inputs])
        res = res if isinstance(res, (tuple, list)) else [res]
        out = []
        for r in res:
            a = np.array(r, dtype=float)
            out.append(a.ravel() if a.shape[1] == 1 else a)
        return out[0] if len(out) == 1 else tuple(out)


Array = np.ndarray


class CompiledModel:
    """A loaded model of one structure (see the module docstring).

    Sizes: N = ``n_dof`` coordinates q in the order of ``coordinates`` ([v_h, w_h, phi,
    eta_<blade>_<mode>..., phi_b<k>...], m and rad), the state x = [q; qd] (2N), the
    parameter vector p in the order of ``parameter_names`` (SI).
    """

    class Corrupt(EnvironmentFailure):
        """An artifact that changed after it was checked, or will not load: exit 4 if it persists."""

    def __init__(self, structure, table: dict, functions: dict, source_dir: Path, library: Path | None, report):
        self.structure = structure
        self.table = table
        self.functions = functions
        self.source_dir, self.library, self.report = source_dir, library, report
        self.parameter_names = [p["name"] for p in table["parameters"]]
        self.coordinates = list(table["coordinates"])
        self.n_dof = int(table["sizes"]["n_dof"])

    # -- the registry's functions (one method each; see ``autobal/registry.py``) ------------------

    def mass_matrix(self, q: Array, p: Array) -> Array:
        """M(q), (N, N)."""
        return self.functions["mass_matrix"](q, p)

    def rhs(self, x: Array, p: Array) -> Array:
        """f(x, p) = [qd; M^-1 F], (2N,)."""
        return self.functions["rhs"](x, p)

    def rhs_jacobian(self, x: Array, p: Array) -> Array:
        """df/dx, (2N, 2N)."""
        return self.functions["rhs_jacobian"](x, p)

    def static_residual(self, q: Array, p: Array) -> Array:
        """r(q) = -F(q, 0), (N,): zero at a fixed point of the rotating frame."""
        return self.functions["static_residual"](q, p)

    def static_jacobian(self, q: Array, p: Array) -> Array:
        """dr/dq, (N, N)."""
        return self.functions["static_jacobian"](q, p)

    def dynamic_residual(self, q: Array, qd: Array, qdd: Array, p: Array) -> Array:
        """E = M(q) qdd - F(q, qd), (N,)."""
        return self.functions["dynamic_residual"](q, qd, qdd, p)

    def residual_jacobian(self, q: Array, qd: Array, qdd: Array, p: Array) -> tuple[Array, Array]:
        """(dE/dq, dE/dqd), each (N, N) (arrowhead; dE/dqdd is ``mass_matrix``)."""
        return self.functions["residual_jacobian"](q, qd, qdd, p)

    def outputs(self, x: Array, p: Array) -> tuple[Array, Array]:
        """(bearing load ||F_b|| (N), blade tip deflections w_i(L_i) of the present blades (m))."""
        return self.functions["outputs"](x, p)

    def energy(self, x: Array, p: Array) -> tuple[Array, Array, Array]:
        """(kinetic T, potential V, Jacobi integral h), J."""
        return self.functions["energy"](x, p)

    @property
    def backend(self) -> str:
        return "compiled" if self.library is not None else "casadi-vm"

    @property
    def n_state(self) -> int:
        return 2 * self.n_dof

    def index(self, coordinate: str) -> int:
        """Position of a coordinate (e.g. "phi_b1") in q."""
        return self.coordinates.index(coordinate)

    def casadi_function(self, name: str):
        """A casadi.Function of registry function ``name`` (compiled via ``external`` if built, from
        the same private verified copy that ctypes loaded)."""
        import casadi as ca

        if self.library is not None:
            return ca.external(name, str(self.library))
        return _deserialize(self.source_dir, name)

    def serialized_function(self, name: str):
        """The casadi.Function of registry function ``name`` deserialized from its ``.casadi`` file:
        an expression graph CasADi can differentiate (AD), unlike the compiled library."""
        return _deserialize(self.source_dir, name)

    @classmethod
    def open(cls, structure, source_dir: Path, binary_dir: Path | None, report) -> "CompiledModel":
        """Every file read here is checked against its manifest as it is read (``cache.read_artifact``);
        the library is loaded from a private copy of the verified bytes (``cache.private_library``)."""
        try:
            table = json.loads(read_artifact(Path(source_dir), [PARAMETERS])[PARAMETERS])
            sz = table["sizes"]
            size_of = registry_sizes(sz["n_dof"], sz["n_par"], sz["n_blades"])
            functions = {}
            library = None
            if binary_dir is not None:
                library = private_library(Path(binary_dir))
                lib = ctypes.CDLL(str(library))
                for spec in REGISTRY:
                    functions[spec.name] = CFunction(lib, spec.name, [size_of[ARGUMENTS[a][0]] for a in spec.inputs])
            else:
                for spec in REGISTRY:
                    functions[spec.name] = VMFunction(_deserialize(source_dir, spec.name))
        except (ArtifactCorrupt, OSError, ValueError, KeyError, TypeError) as e:
            raise cls.Corrupt(str(e).splitlines()[0][:200] if str(e) else type(e).__name__) from None
        except AttributeError as e:  # a library without the registry's symbols
            raise cls.Corrupt(f"library lacks a registry symbol ({str(e).splitlines()[0][:200]})") from None
        return cls(structure, table, functions, Path(source_dir), library, report)


def _deserialize(source_dir: Path, name: str):
    import casadi as ca

    try:
        text = read_artifact(Path(source_dir), [casadi_file(name)])[casadi_file(name)].decode()
    except (ArtifactCorrupt, UnicodeDecodeError) as e:
        raise CompiledModel.Corrupt(f"{casadi_file(name)}: {e}") from None
    payload = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    try:
        return ca.Function.deserialize(payload)
    except Exception as e:  # CasADi raises RuntimeError on a damaged stream
        raise CompiledModel.Corrupt(f"{casadi_file(name)}: {str(e).splitlines()[0][:200]}") from None

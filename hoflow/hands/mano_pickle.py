"""Read official MANO model files (``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``) without chumpy.

The official files are Python-2 pickles (open with ``encoding='latin1'``) in which
``shapedirs`` is a chumpy ``chumpy.reordering.Select`` over a ``chumpy.ch.Ch`` and
``J_regressor`` a ``scipy.sparse.csc_matrix`` stored under the old module path
``scipy.sparse.csc``. :class:`RestrictedMANOUnpickler` resolves only a whitelist of globals
(numpy array reconstruction, scipy sparse matrices, a few builtins) and maps every ``chumpy.*``
class to an inert stub that just keeps its ``__setstate__`` state. Anything else (e.g.
``os.system``) is refused, so loading a file never executes arbitrary code.

A stub is evaluated as: ``Ch`` -> its ``x``; ``Select`` -> ``a.x.ravel()[idxs]
.reshape(preferred_shape)``; any other chumpy node -> a clear error.

Also accepted: an already-clean pickle (plain numpy ``shapedirs``) and an ``.npz`` with the
same keys (:func:`save_mano_npz` writes one).
"""

from __future__ import annotations

import copyreg
import io
import os
import pickle
from pathlib import Path

import numpy as np

from hoflow.errors import InputError

__all__ = ["RestrictedMANOUnpickler", "ChumpyStub", "load_mano_data", "save_mano_npz",
           "MANO_KEYS", "MANO_SHAPES"]

# Keys every MANO file holds and the shapes the layer relies on (datasets.md §2.3).
MANO_SHAPES: dict[str, tuple[int, ...]] = {
    "v_template": (778, 3), "f": (1538, 3), "J_regressor": (16, 778), "J": (16, 3),
    "kintree_table": (2, 16), "weights": (778, 16), "posedirs": (778, 3, 135),
    "shapedirs": (778, 3, 10), "hands_components": (45, 45), "hands_mean": (45,),
}
MANO_KEYS: tuple[str, ...] = tuple(MANO_SHAPES) + ("hands_coeffs", "bs_style", "bs_type")
# Keys the model actually needs; the others are optional.
_REQUIRED = ("v_template", "f", "J_regressor", "kintree_table", "weights", "posedirs",
             "shapedirs", "hands_components", "hands_mean")


# ----------------------------------------------------------------------------- chumpy stubs
class ChumpyStub:
    """Inert stand-in for any chumpy class: stores the pickled state, executes nothing."""

    chumpy_class = "chumpy.?"

    def __init__(self, *args, **kwargs):  # args of NEWOBJ / REDUCE are ignored on purpose
        pass

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict_state, slot_state)
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{self.chumpy_class}: unexpected pickled state "
                                         f"of type {type(state).__name__}")
        self.__dict__.update(state)

    def evaluate(self) -> np.ndarray:
        """The numeric value of this chumpy node as a numpy array."""
        state = self.__dict__
        if {"a", "idxs", "preferred_shape"} <= state.keys():  # chumpy.reordering.Select
            base = _as_array(state["a"], f"{self.chumpy_class}.a")
            idxs = np.asarray(_as_array(state["idxs"], f"{self.chumpy_class}.idxs"),
                              dtype=np.int64).ravel()
            shape = tuple(int(s) for s in np.atleast_1d(state["preferred_shape"]))
            return base.ravel()[idxs].reshape(shape)
        if "x" in state:  # chumpy.ch.Ch: a plain array wrapper
            return _as_array(state["x"], f"{self.chumpy_class}.x")
        raise pickle.UnpicklingError(
            f"{self.chumpy_class}: chumpy operation nodes other than Ch/Select are not "
            f"supported (state keys {sorted(state)})")


def _chumpy_stub_class(module: str, name: str) -> type:
    return type(name, (ChumpyStub,), {"chumpy_class": f"{module}.{name}", "__module__": __name__})


def _as_array(value, what: str) -> np.ndarray:
    if isinstance(value, ChumpyStub):
        return value.evaluate()
    if _is_sparse(value):
        try:
            return np.asarray(value.toarray())
        except Exception:
            return _rebuild_sparse(value, what)
    try:
        return np.asarray(value)
    except Exception as exc:  # pragma: no cover - defensive
        raise pickle.UnpicklingError(f"{what}: not array-like ({type(value).__name__})") from exc


def _rebuild_sparse(value, what: str) -> np.ndarray:
    """Densify a sparse matrix from its raw pickled state, in case an old SciPy's attribute
    layout does not match the installed class (data/indices/indptr + _shape or shape)."""
    import scipy.sparse as sp

    state = getattr(value, "__dict__", {})
    shape = state.get("_shape", state.get("shape"))
    kind = type(value).__name__[:3]
    if kind not in ("csc", "csr") or not {"data", "indices", "indptr"} <= state.keys() \
            or shape is None:
        raise pickle.UnpicklingError(f"{what}: unreadable sparse matrix (state keys "
                                     f"{sorted(state)})")
    cls = sp.csr_matrix if kind == "csr" else sp.csc_matrix
    return cls((state["data"], state["indices"], state["indptr"]),
               shape=tuple(int(s) for s in shape)).toarray()


def _is_sparse(value) -> bool:
    import scipy.sparse as sp
    return sp.issparse(value)


# ----------------------------------------------------------------------------- the unpickler
def _allowed_globals() -> dict[tuple[str, str], object]:
    import scipy.sparse as sp

    try:
        from numpy._core import multiarray as _ma, numeric as _num  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray as _ma, numeric as _num  # type: ignore[no-redef]

    allowed: dict[tuple[str, str], object] = {}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(mod, "_reconstruct")] = _ma._reconstruct
        allowed[(mod, "scalar")] = _ma.scalar
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        if hasattr(_num, "_frombuffer"):
            allowed[(mod, "_frombuffer")] = _num._frombuffer
    allowed[("numpy", "ndarray")] = np.ndarray
    allowed[("numpy", "dtype")] = np.dtype
    # Old and new homes of the sparse matrix classes (the MANO pkl uses scipy.sparse.csc).
    for kind in ("csc", "csr", "coo"):
        cls = getattr(sp, f"{kind}_matrix")
        for mod in ("scipy.sparse", f"scipy.sparse.{kind}", f"scipy.sparse._{kind}"):
            allowed[(mod, f"{kind}_matrix")] = cls
    # Builtins that dicts / sets / objects need (Python-2 names too: fix_imports is bypassed
    # because find_class is overridden).
    for mod in ("builtins", "__builtin__"):
        for name, obj in (("object", object), ("set", set), ("frozenset", frozenset),
                          ("list", list), ("dict", dict), ("tuple", tuple),
                          ("complex", complex), ("bytearray", bytearray),
                          ("slice", slice)):
            allowed[(mod, name)] = obj
    for mod in ("copyreg", "copy_reg"):
        allowed[(mod, "_reconstructor")] = copyreg._reconstructor
    # Python-3 protocol-2 pickles store bytes as _codecs.encode(text, 'latin1').
    allowed[("_codecs", "encode")] = _safe_codecs_encode
    return allowed


def _safe_codecs_encode(obj, encoding="utf-8", errors="strict"):
    if not isinstance(obj, str) or encoding.lower().replace("-", "") not in ("latin1",
                                                                             "utf8", "ascii"):
        raise pickle.UnpicklingError(f"_codecs.encode with encoding {encoding!r} is not allowed")
    return obj.encode(encoding, errors)


class RestrictedMANOUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that resolves only whitelisted globals (see module docstring)."""

    def __init__(self, file):
        super().__init__(file, encoding="latin1")
        self._allowed = _allowed_globals()

    def find_class(self, module: str, name: str):
        if module == "chumpy" or module.startswith("chumpy."):
            return _chumpy_stub_class(module, name)
        try:
            return self._allowed[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"a reference to '{module}.{name}' (refused: only numpy / scipy.sparse / "
                f"chumpy data may appear in a MANO file; loading it could execute code)"
            ) from None

    def persistent_load(self, pid):  # pragma: no cover - MANO pickles have none
        raise pickle.UnpicklingError("a persistent id (refused)")


# ----------------------------------------------------------------------------- public loaders
def _read_raw(path: Path) -> dict:
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except ValueError as exc:
            raise InputError(path, None, "an .npz of plain arrays (no pickled objects)",
                             got=str(exc)) from None
    with open(path, "rb") as f:
        data = f.read()
    try:
        raw = RestrictedMANOUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as exc:
        raise InputError(path, None, "a MANO model pickle", got=str(exc)) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError) as exc:
        raise InputError(path, None, "a readable MANO model pickle",
                         got=f"{type(exc).__name__}: {exc}") from None
    if not isinstance(raw, dict):
        raise InputError(path, None, "a pickled dict of MANO arrays",
                         got=type(raw).__name__)
    return raw


def load_mano_data(path: str | os.PathLike) -> dict[str, np.ndarray | str]:
    """Load a MANO ``.pkl`` (official chumpy or clean) or ``.npz`` into plain numpy.

    Returns a dict with (at least) the required keys, converted as:
    ``v_template`` (778,3), ``J`` (16,3), ``weights`` (778,16), ``posedirs`` (778,3,135),
    ``shapedirs`` (778,3,10), ``hands_components`` (45,45), ``hands_mean`` (45,),
    ``hands_coeffs`` (N,45) as float64; ``J_regressor`` dense (16,778) float64;
    ``f`` (1538,3) int64; ``kintree_table`` (2,16) int64 with the root parent as -1;
    ``bs_style`` / ``bs_type`` as str. Lengths in metres.

    Raises:
        InputError: missing file, unreadable / non-MANO / malicious pickle, missing key or
            wrong shape (one line naming the file and the field).
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise InputError(path, None, "an existing MANO model file (.pkl or .npz)",
                         got="no such file")
    raw = _read_raw(path)
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise InputError(path, ", ".join(missing), "the MANO model keys "
                         f"{', '.join(_REQUIRED)}", got=f"keys {sorted(raw)}")
    out: dict[str, np.ndarray | str] = {}
    for key, value in raw.items():
        if key in ("bs_style", "bs_type"):
            out[key] = str(np.asarray(value).item() if isinstance(value, np.ndarray) else value)
            continue
        try:
            arr = _as_array(value, f"{path}: {key}")
        except pickle.UnpicklingError as exc:
            raise InputError(path, key, "a numeric array", got=str(exc)) from None
        if key in ("f", "kintree_table"):
            arr = arr.astype(np.int64)
            if key == "kintree_table":
                arr = arr.copy()
                arr[0, 0] = -1  # stored as 2**32 - 1 (uint32 "-1")
        elif arr.dtype.kind in "fiub":
            arr = arr.astype(np.float64)
        out[key] = arr
    for key, shape in MANO_SHAPES.items():
        got = tuple(np.shape(out[key])) if key in out else shape
        if got != shape:
            raise InputError(path, key, f"shape {shape}", got=got)
    return out


def save_mano_npz(src: str | os.PathLike, dst: str | os.PathLike, force: bool = False) -> Path:
    """Convert a MANO ``.pkl`` to a chumpy-free ``.npz`` (also readable by ``smplx.MANO(...,
    ext='npz')``); ``kintree_table`` keeps its original uint32 root for compatibility."""
    from hoflow.utils.io import atomic_save_npz, check_writable

    check_writable(dst, force)
    data = load_mano_data(src)
    arrays = {k: (np.asarray(v) if not isinstance(v, str) else np.array(v))
              for k, v in data.items()}
    kt = arrays["kintree_table"].copy()
    kt[0, 0] = 4294967295
    arrays["kintree_table"] = kt.astype(np.int64)
    return atomic_save_npz(dst, arrays, force=force)

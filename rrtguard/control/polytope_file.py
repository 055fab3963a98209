"""Polytope-set files (.npz): written atomically, read as data only, re-proven before use.

``save(P, path)`` writes every field (no pickles).  ``load(path, model, cls)`` reads them as data only
(``files.read_npz``: a regular file, every header before any array, no objects), checks each (names, shapes,
finite, in range: one ValueError ``"{path}: field ..."``), that the file was proven for this network, and then
proves the claim again (``polytope_verify.verify``, about 10 s on the cart-pole): a file edited by hand is never
trusted, whatever it says its slack was.  A proof is cached per file content in this process.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..boxes import Box

__all__ = ["save", "load", "KIND"]

KIND = "rrtguard polytope set v1"
_VECTORS = ("x0", "u0", "x_lo", "x_hi", "u_lo", "u_hi", "eps_x", "eps_y", "eps_u")
_SCALARS = ("separation", "slack", "volume_fraction", "seconds")
_NAN_OK = ("slack", "volume_fraction", "seconds")
_KINDS = dict.fromkeys(("kind", "H", "h", "K", "model_digest", *_VECTORS, *_SCALARS), "biufU")
_MAX_ENTRIES, _MAX_BYTES = 50_000_000, 2**30   # a polytope of 10^6 faces in 50 dims is far past any proof
_PROVEN: dict = {}


def _arrays(P) -> dict[str, np.ndarray]:
    return {"kind": np.array(KIND), "H": P.H, "h": P.h, "K": P.K, "x0": P.x0, "u0": P.u0,
            "x_lo": P.state_box.lower, "x_hi": P.state_box.upper, "u_lo": P.control_box.lower,
            "u_hi": P.control_box.upper, "eps_x": P.eps_x, "eps_y": P.eps_y, "eps_u": P.eps_u,
            "model_digest": np.array(P.model_digest), **{k: np.array(float(getattr(P, k))) for k in _SCALARS}}


def save(P, path) -> None:
    """Write ``P`` to ``path`` atomically (``files.atomic_write``)."""
    import io

    from ..files import atomic_write

    buf = io.BytesIO()
    np.savez(buf, **_arrays(P))
    atomic_write(path, buf.getvalue())


def _content_digest(a: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(a):
        v = np.asarray(a[k])
        h.update(k.encode())
        h.update(str(v.dtype).encode() + str(v.shape).encode())
        h.update(v.tobytes())
    return h.hexdigest()


def is_polytope_file(path) -> bool:
    """A probe, reading only the 'kind' member (no FIFO opened, no header believed): True for a regular .npz file
    whose 'kind' is ours; anything else (missing, empty, corrupt, a cell set) is for the cell sets' loader to name."""
    import zipfile

    from ..files import npy_header, regular_file

    try:
        regular_file(path, "polytope set file")
        with zipfile.ZipFile(path) as zf, zf.open("kind.npy") as f:
            shape, dtype = npy_header(f)
            if shape != () or dtype.kind != "U" or dtype.itemsize > 4 * 256:
                return False
            return str(np.frombuffer(f.read(dtype.itemsize), dtype=dtype)[0]) == KIND
    except Exception:   # noqa: BLE001 -- not ours, whatever it is: ValueError, KeyError, BadZipFile, OSError, ...
        return False


def load(path, model, cls):
    """The set (of class ``cls``, ``PolytopeSet``) in ``path``, proven again for ``model``; ValueError
    ``"{path}: ..."`` on any defect."""
    from ..files import BadNpz, read_npz, regular_file
    from .polytope_verify import verify

    path = Path(path)
    st = regular_file(path, "polytope set file")
    try:   # every field optional here, any plain dtype: ``_build`` names what is missing or of the wrong kind
        a = read_npz(path, st.st_size, {}, _KINDS, "a polytope set file", _MAX_ENTRIES, _MAX_BYTES)
    except BadNpz as e:
        raise ValueError(f"{path}: not a valid polytope set file ({e})") from None
    P = _build(path, a, model, cls)
    key = _content_digest(a)
    if key in _PROVEN:
        return _PROVEN[key]
    proof = verify(model, P)
    if not proof.ok:
        raise ValueError(f"{path}: the set's claim does not hold for this network ({proof.reason}): refused")
    P = cls(**{**P.__dict__, "slack": proof.slack})
    _PROVEN[key] = P
    return P


def _build(path, a: dict, model, cls):
    """The set the arrays describe, every field checked (one ValueError naming the file and the field)."""
    from .invariant import fingerprints

    if "kind" not in a or a["kind"].dtype.kind != "U" or str(a["kind"]) != KIND:
        raise ValueError(f"{path}: field 'kind': not a polytope set file (expected {KIND!r})")
    for k in ("H", "h", "K", "model_digest") + _VECTORS + _SCALARS:
        if k not in a:
            raise ValueError(f"{path}: field '{k}' is missing")
    for k in ("H", "h", "K") + _VECTORS + _SCALARS:
        if not (a[k].dtype.kind in "fi" and (k in _NAN_OK or np.isfinite(a[k]).all())):   # records may be NaN
            raise ValueError(f"{path}: field '{k}' must hold finite numbers")
    n, m = a["x0"].size, a["u0"].size
    faces = a["H"].shape[0] if a["H"].ndim == 2 else -1
    shapes = {"H": (faces, n), "h": (faces,), "K": (m, n), "x0": (n,), "u0": (m,), "x_lo": (n,), "x_hi": (n,),
              "u_lo": (m,), "u_hi": (m,), "eps_x": (n,), "eps_y": (n,), "eps_u": (m,)}
    for k, shape in shapes.items():
        if a[k].shape != shape:
            raise ValueError(f"{path}: field '{k}' has shape {a[k].shape}, expected {shape}")
    if faces < 1:
        raise ValueError(f"{path}: field 'H' has no faces")
    for k in ("eps_x", "eps_y", "eps_u"):
        if (a[k] < 0).any():
            raise ValueError(f"{path}: field '{k}' must be >= 0")
    if not float(a["separation"]) > 0:
        raise ValueError(f"{path}: field 'separation' must be > 0")
    try:
        model.check_io(n, m, where=f"{path}: the network")
        X, U = Box(a["x_lo"], a["x_hi"]), Box(a["u_lo"], a["u_hi"])
    except ValueError as e:
        raise ValueError(f"{path}: fields 'x0' / 'u0' / 'x_lo' / 'x_hi' / 'u_lo' / 'u_hi': {e}") from None
    digest = fingerprints(model, X, U, a["eps_x"], a["eps_u"], a["eps_y"], [])["model"]
    if a["model_digest"].dtype.kind != "U" or str(a["model_digest"]) != digest:
        raise ValueError(f"{path}: field 'model_digest': the set was proven for another network")
    f = {k: np.asarray(a[k], float) for k in ("H", "h", "K", "x0", "u0", "eps_x", "eps_y", "eps_u")}
    return cls(**f, state_box=X, control_box=U, model_digest=digest,
               **{k: float(a[k]) for k in _SCALARS})

"""Invariant-set files (.npz): written atomically, read as data only, bound to their contents by digests.

A file holds the cells (X, base grid, leaf levels and indices, periodic dims), membership, the witness control
table and sequences, the separation, eps_y, the fingerprints of the inputs it was computed for and the free
volume, plus one digest per field and a digest of them all.  ``load`` reads every array's header first (names,
dtypes, shapes, sizes: nothing is allocated for a header that claims 10^15 entries), then the values, checks each
field (finite, in range, consistent shapes, leaves tiling X) and the digests: a field edited by hand is named.
A digest is not a signature -- whoever edits the file can recompute it -- so the set's *meaning* is checked where
it is first used (``InvariantSet.ensure_verified``, cached by digest): an edited set is re-verified, never trusted.

``save`` writes to a unique temporary file in the target folder and renames it over the target (``os.replace``),
so concurrent writers never share a temporary name and readers never see half a file.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from ..boxes import Box
from ..files import BadNpz, read_npz, regular_file
from .invariant_cells import Cells, check_tiling
from .invariant_compute import HULLS

__all__ = ["save", "load", "content_digest", "KIND"]

KIND = "rrtguard-invariant-2"
#: numbers a file may hold in all (headers are checked before any array is read)
MAX_ENTRIES = 200_000_000
_MAX_BYTES = 4 * 2**30
# name -> dtype kinds allowed; every field is required
_FIELDS = {"kind": "U", "x_lower": "f", "x_upper": "f", "base": "iu", "level": "iu", "index": "iu",
           "periodic": "iu", "alive": "bu", "controls": "f", "seq": "iu", "wlen": "iu", "separation": "f",
           "eps_y": "f", "free_volume": "f", "seconds": "f", "iterations": "iu", "fp": "U", "digests": "U",
           "digest": "U", "options": "U"}
_DIGESTED = ("kind", "x_lower", "x_upper", "base", "level", "index", "periodic", "alive", "controls", "seq", "wlen",
             "separation", "eps_y", "free_volume", "fp", "options")
# fields a file may lack (then their default), digested when present: "hull" -- absent for hulls "measured", so
# such a set's file is the one written before the field existed
_OPTIONAL = {"hull": "U"}
_FP_FIELDS = ("model", "state_box", "control_box", "eps_x", "eps_u", "eps_y", "obstacles")


def _arrays(C) -> dict[str, np.ndarray]:
    cells = C.cells
    big = int(max(cells.base.max(initial=1) << cells.depth, 1))
    idt = np.int16 if big < 2**15 else np.int32
    sdt = np.int16 if C.controls.shape[0] < 2**15 else np.int32
    return {"kind": np.array(KIND), "x_lower": C.state_box.lower, "x_upper": C.state_box.upper,
            "base": cells.base.astype(np.int64), "level": cells.level.astype(np.int8),
            "index": cells.index.astype(idt), "periodic": np.asarray(cells.periodic, np.int64),
            "alive": C.alive.astype(bool), "controls": C.controls, "seq": C.seq.astype(sdt),
            "wlen": C.wlen.astype(np.int8), "separation": np.float64(C.separation), "eps_y": C.eps_y,
            "free_volume": np.float64(C.free_volume), "fp": np.array([f"{k}={C.fp[k]}" for k in _FP_FIELDS]),
            "options": np.array(C.options), **({} if C.hull == "measured" else {"hull": np.array(C.hull)})}


def _field_digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.kind}{a.shape}".encode())
    if a.dtype.kind == "U":
        h.update("\0".join(np.atleast_1d(a).tolist()).encode())
    else:   # the values, not their storage type: an int16 index and its int64 copy digest the same
        h.update(np.ascontiguousarray(a.astype(np.float64 if a.dtype.kind == "f" else np.int64)).tobytes())
    return h.hexdigest()[:16]


def _digested(arrays: dict) -> tuple[str, ...]:
    return _DIGESTED + tuple(k for k in _OPTIONAL if k in arrays)


def _digests(arrays: dict) -> tuple[dict, str]:
    keys = _digested(arrays)
    per = {k: _field_digest(np.asarray(arrays[k])) for k in keys}
    whole = hashlib.sha256("".join(f"{k}={per[k]};" for k in keys).encode()).hexdigest()[:24]
    return per, whole


def content_digest(C) -> str:
    """The digest of everything a set claims (what ``save`` writes as ``digest``)."""
    return _digests(_arrays(C))[1]


def save(C, path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = _arrays(C)
    per, whole = _digests(arrays)
    arrays.update(seconds=np.float64(C.seconds), iterations=np.int64(C.iterations),
                  digests=np.array([f"{k}={per[k]}" for k in _digested(arrays)]), digest=np.array(whole))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)   # mkstemp makes it private; the set is an ordinary file
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)   # atomic: a reader sees the old file or the new one, never half of one
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


_Bad = BadNpz   # a field's defect: load names the file around it


def load(path, cls):
    """The set (of class ``cls``, ``InvariantSet``) in ``path``; one ValueError ``"{path}: ..."`` naming the field
    for any problem."""
    path = Path(path)
    st = regular_file(path, "invariant file")
    try:
        arrays = _read(path, st.st_size)
        C = _build(arrays, cls)
    except _Bad as exc:
        raise ValueError(f"{path}: not a valid invariant file ({exc})") from None
    return C


def _read(path: Path, size: int) -> dict[str, np.ndarray]:
    return read_npz(path, size, _FIELDS, _OPTIONAL, "an invariant file", MAX_ENTRIES, _MAX_BYTES)


def _build(a: dict, cls):
    if str(a["kind"]) != KIND:
        raise _Bad(f"field kind: {str(a['kind'])[:40]!r}, expected {KIND!r} (recompute it with rrtguard invariant)")
    lo, hi = np.asarray(a["x_lower"], float), np.asarray(a["x_upper"], float)
    if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0 or not (np.all(np.isfinite(lo)) and
                                                                     np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise _Bad("field x_lower / x_upper: not a finite box with lower < upper")
    n = lo.size
    base = np.asarray(a["base"])
    if base.shape != (n,) or np.any(base < 1) or np.any(base > 2**20):
        raise _Bad(f"field base: expected {n} cell counts in 1..2^20, got {base.tolist()[:8]}")
    level, index = np.asarray(a["level"]), np.asarray(a["index"])
    N = level.shape[0] if level.ndim == 1 else -1
    if N < 1:
        raise _Bad("field level: no cells")
    if index.shape != (N, n):
        raise _Bad(f"field index: shape {index.shape}, expected ({N}, {n})")
    if np.any(level < 0) or np.any(level > 20):
        raise _Bad("field level: levels must lie in 0..20")
    if np.any(index < 0) or np.any(index.astype(np.int64) >= (base.astype(np.int64)[None, :] << level.astype(
            np.int64)[:, None])):
        raise _Bad("field index: a cell index lies outside its level's grid")
    periodic = np.asarray(a["periodic"]).reshape(-1)
    if np.any(periodic < 0) or np.any(periodic >= n) or np.unique(periodic).size != periodic.size:
        raise _Bad(f"field periodic: state dimensions 0..{n - 1}, each once, got {periodic.tolist()}")
    if int(np.prod(base.astype(np.int64) << int(level.max()), dtype=object)) > MAX_ENTRIES:
        raise _Bad("field level: the finest grid would have more than "
                   f"{MAX_ENTRIES:,} cells")
    alive = np.asarray(a["alive"])
    controls, seq, wlen = np.asarray(a["controls"], float), np.asarray(a["seq"]), np.asarray(a["wlen"])
    if alive.shape != (N,):
        raise _Bad(f"field alive: shape {alive.shape}, expected ({N},)")
    if not np.all((alive == 0) | (alive == 1)):
        raise _Bad("field alive: entries must be 0 or 1")
    if controls.ndim != 2 or controls.shape[0] < 1 or not np.all(np.isfinite(controls)):
        raise _Bad("field controls: expected a finite (M, n_u) table")
    if seq.ndim != 2 or seq.shape[0] != N or seq.shape[1] < 1:
        raise _Bad(f"field seq: shape {seq.shape}, expected ({N}, k)")
    if np.any(seq < -1) or np.any(seq >= controls.shape[0]):
        raise _Bad("field seq: an index outside the control table")
    if wlen.shape != (N,) or np.any(wlen < 0) or np.any(wlen > seq.shape[1]):
        raise _Bad(f"field wlen: expected ({N},) lengths in 0..{seq.shape[1]}")
    k = np.arange(seq.shape[1])[None, :]
    if np.any((k < wlen[:, None]) & (seq < 0)):
        raise _Bad("field seq: a witness step without a control")
    sep = float(np.asarray(a["separation"]).reshape(-1)[0]) if np.asarray(a["separation"]).size == 1 else np.nan
    if not (np.isfinite(sep) and sep > 0):
        raise _Bad(f"field separation: must be a finite number > 0, got {sep}")
    eps_y = np.asarray(a["eps_y"], float)
    if eps_y.shape != (n,) or not np.all(np.isfinite(eps_y)) or np.any(eps_y < 0):
        raise _Bad(f"field eps_y: expected {n} finite numbers >= 0")
    fv = np.asarray(a["free_volume"], float)
    if fv.size != 1 or not (np.isfinite(fv.reshape(-1)[0]) and fv.reshape(-1)[0] > 0):
        raise _Bad("field free_volume: must be a finite number > 0")
    try:
        fp = dict(str(s).split("=", 1) for s in np.atleast_1d(a["fp"]).tolist())
    except ValueError:
        raise _Bad("field fp: entries must read field=hash") from None
    if set(fp) != set(_FP_FIELDS):
        raise _Bad(f"field fp: expected the fingerprints of {', '.join(_FP_FIELDS)}")
    # the digests: which field was edited
    stored = {}
    for s in np.atleast_1d(a["digests"]).tolist():
        key, _, val = str(s).partition("=")
        stored[key] = val
    per, whole = _digests({k: a[k] for k in _digested(a)})
    for key in _digested(a):
        if stored.get(key) != per[key]:
            raise _Bad(f"field {key}: its contents do not match the digest written with the file (edited?)")
    if str(a["digest"]) != whole:
        raise _Bad("field digest: does not match the file's contents (edited?)")
    options = str(a["options"])
    if len(options) > 1000:
        raise _Bad("field options: longer than 1000 characters")
    hull = str(a["hull"]) if "hull" in a else "measured"
    if hull not in HULLS:
        raise _Bad(f"field hull: {hull[:40]!r}, expected one of {', '.join(map(repr, HULLS))}")
    X = Box(lo, hi, name="x")
    cells = Cells(X, base, level.astype(np.int8), index.astype(np.int64), tuple(int(d) for d in periodic))
    try:
        check_tiling(cells, "cells")
    except ValueError as exc:
        raise _Bad(f"fields level / index: {str(exc).removeprefix('cells: ')}") from None
    out = cls.from_cells(cells, alive.astype(bool), controls, seq.astype(np.int32), wlen.astype(np.int8), sep, fp,
                         eps_y, float(fv.reshape(-1)[0]), _scalar(a, "seconds", float), _scalar(a, "iterations", int))
    out.options, out.hull = options, hull
    return out


def _scalar(a: dict, name: str, kind):
    v = np.asarray(a[name]).reshape(-1)
    if v.size != 1 or not np.isfinite(v[0]):
        raise _Bad(f"field {name}: expected one finite number")
    return kind(v[0])

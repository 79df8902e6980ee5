"""The cache of solved observer designs: the default design shipped in the package, and every
other verified design stored in ``<cache>/nuio/`` keyed by the sha256 of the model and options.

A file is used only when its content and model hashes match and it verifies again; a stale or
corrupted file is never used (docs/observer.md, "The design cache").
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from firmware_sim.fcs.lmi.design import (
    DESIGN_VERSION,
    DesignError,
    DesignResult,
    design_observer,
    model_hash,
    nominal_parameters,
    verify_design,
)
from firmware_sim.fcs.lmi.options import DEFAULT_OPTIONS, DesignOptions
from firmware_sim.fcs.lmi.system import DEFAULT_DT, N_XBAR, N_Y
from firmware_sim.fcs.nuio import DEFAULT_DERIV_TAU, NuioGains, discretise
from firmware_sim.model.airframe import Airframe
from link.cache_dir import cache_root

_SHIPPED = Path(__file__).resolve().parent / "data" / "default_design.npz"


class CacheError(RuntimeError):
    """A design file is unreadable, corrupted, or made for another model/options."""


def cache_path(key: str, directory: Path | None = None) -> Path:
    """File of the design with model hash ``key``: ``<directory>/design-<key>.npz``, where the
    directory defaults to ``<cache>/nuio`` (:func:`link.cache_dir.cache_root`)."""
    return (directory or cache_root() / "nuio") / f"design-{key}.npz"


def shipped_design_path() -> Path:
    """The default design shipped inside the package."""
    return _SHIPPED


def _content_hash(arrays: dict[str, np.ndarray], meta: str) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        h.update(k.encode())
        h.update(np.ascontiguousarray(arrays[k], dtype="<f8").tobytes())
    h.update(meta.encode())
    return h.hexdigest()


def save_design(result: DesignResult, path: Path) -> Path:
    """Write a verified design (atomically) as a small .npz with its model and content hashes."""
    if not result.verified or result.P is None or result.P_nom is None:
        raise DesignError(f"refusing to store a design with status {result.status}")
    arrays = {
        "P": np.asarray(result.P, dtype="<f8"),
        "H": np.asarray(result.H, dtype="<f8"),
        "L1": np.asarray(result.L1, dtype="<f8"),
        "P_nom": np.asarray(result.P_nom, dtype="<f8"),
        "scalars": np.array([result.dt, float(result.gamma), result.eps], dtype="<f8"),
    }
    meta = json.dumps(
        {
            "version": DESIGN_VERSION,
            "model_hash": result.model_hash,
            "options": result.options.to_dict(),
            "solve_time_s": result.solve_time_s,
        },
        sort_keys=True,
    )
    content = _content_hash(arrays, meta)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".nuio-", suffix=".npz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta=np.array(meta), content_sha256=np.array(content), **arrays)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


#: the designs this process read and verified, by (path, sha256 of the file's bytes, expected
#: key): the same bytes verify the same way, so each file is verified once per process (a
#: batch or campaign builds many simulations, each loading the observer's design)
_VERIFIED: dict[tuple[str, str, str | None], DesignResult] = {}
_VERIFIED_MAX = 8


def read_design_file(path: Path, expected_key: str | None = None) -> DesignResult:
    """Read and re-verify a design file. Raises CacheError when it is unreadable, its content hash
    does not match (corrupted), its model hash differs from ``expected_key`` or from the hash of
    its own stored model (stale), or it fails verification. A file whose bytes this process has
    verified already is not verified again (a copy of that result is returned); a file whose
    bytes changed is read and verified anew."""
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise CacheError(f"{path}: unreadable design file ({type(e).__name__}: {e})") from None
    memo_key = (str(path), hashlib.sha256(raw).hexdigest(), expected_key)
    known = _VERIFIED.get(memo_key)
    if known is not None:
        return copy.deepcopy(known)
    r = _read_design_bytes(path, raw, expected_key)
    if len(_VERIFIED) >= _VERIFIED_MAX:
        _VERIFIED.pop(next(iter(_VERIFIED)))
    _VERIFIED[memo_key] = copy.deepcopy(r)
    return r


def _read_design_bytes(path: Path, raw: bytes, expected_key: str | None) -> DesignResult:
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            meta_s = str(z["meta"][()])
            content = str(z["content_sha256"][()])
            arrays = {k: np.array(z[k]) for k in ("P", "H", "L1", "P_nom", "scalars")}
    except Exception as e:
        raise CacheError(f"{path}: unreadable design file ({type(e).__name__}: {e})") from None
    if _content_hash(arrays, meta_s) != content:
        raise CacheError(f"{path}: content hash mismatch (corrupted file)")
    try:
        meta = json.loads(meta_s)
        options = DesignOptions.from_dict(meta["options"])
        key = str(meta["model_hash"])
        dt, gamma, eps = (float(v) for v in arrays["scalars"])
    except Exception as e:
        raise CacheError(f"{path}: bad metadata ({type(e).__name__}: {e})") from None
    if meta.get("version") != DESIGN_VERSION:
        raise CacheError(f"{path}: design version {meta.get('version')} != {DESIGN_VERSION}")
    if model_hash(arrays["P_nom"], dt, options) != key:
        raise CacheError(f"{path}: stored model hash does not match its own model (stale)")
    if expected_key is not None and key != expected_key:
        raise CacheError(f"{path}: made for another model/options (stale)")
    shapes = {"P": (N_XBAR, N_XBAR), "H": (N_XBAR, N_Y), "L1": (N_XBAR, N_Y)}
    for k, shp in shapes.items():
        if arrays[k].shape != shp:
            raise CacheError(f"{path}: {k} has shape {arrays[k].shape}, expected {shp}")
    r = DesignResult(
        status="refused",
        options=options,
        dt=dt,
        model_hash=key,
        gamma_asked=options.gamma,
        gamma=gamma,
        P=arrays["P"],
        H=arrays["H"],
        L1=arrays["L1"],
        eps=eps,
        solver_status="cached",
        solve_time_s=float(meta.get("solve_time_s", 0.0)),
        P_nom=arrays["P_nom"],
    )
    v = verify_design(r)
    if not v.ok:
        raise CacheError(f"{path}: stored design fails verification: {'; '.join(v.reasons)}")
    r.status = "verified"
    return r


def load_design(
    airframe: Airframe | np.ndarray | None = None,
    options: DesignOptions | None = None,
    dt: float = DEFAULT_DT,
    *,
    directory: Path | None = None,
    use_shipped: bool = True,
    store: bool = True,
) -> DesignResult:
    """A verified design for this nominal airframe, options and dt.

    Looks in the shipped default file, then the user cache (``directory``, default
    ``<cache>/nuio``), accepting a file only when its model hash matches and it is intact and
    verifies again; otherwise solves (no relaxation), refuses an unverified result with
    DesignError, and stores the new design in the user cache. ``result.source`` tells which path
    was taken. Stale or corrupted files are never used (they are overwritten by the new solve).
    """
    o = options or DEFAULT_OPTIONS
    P_nom = nominal_parameters(airframe)
    key = model_hash(P_nom, float(dt), o)
    problems: list[str] = []
    if use_shipped and _SHIPPED.exists():
        try:
            r = read_design_file(_SHIPPED, key)
            r.source = "shipped"
            return r
        except CacheError as e:
            problems.append(str(e))
    path = cache_path(key, directory)
    if path.exists():
        try:
            r = read_design_file(path, key)
            r.source = "cache"
            return r
        except CacheError as e:
            problems.append(str(e))
            warnings.warn(f"ignoring design cache file: {e}", RuntimeWarning, stacklevel=2)
    r = design_observer(P_nom, o, dt, relax=False)
    if not r.verified:
        raise DesignError(
            f"no verified observer design for these options ({r.status}): {r.message}"
            + (f" [cache: {'; '.join(problems)}]" if problems else "")
        )
    r.source = "solved"
    if store:
        try:
            save_design(r, path)
        except OSError as e:
            warnings.warn(f"could not store design in {path}: {e}", RuntimeWarning, stacklevel=2)
    return r


def write_shipped_default(dt: float = DEFAULT_DT) -> DesignResult:
    """Re-solve the default design and write it to the package data file (maintainers)."""
    r = design_observer(None, DEFAULT_OPTIONS, dt, relax=False)
    if not r.verified:
        raise DesignError(f"default design not verified: {r.message}")
    save_design(r, _SHIPPED)
    return r


def default_gains(
    airframe: Airframe | None = None,
    options: DesignOptions | None = None,
    dt: float = DEFAULT_DT,
    deriv_tau: float = DEFAULT_DERIV_TAU,
) -> NuioGains:
    """The NUIO's discrete gains (eq. 19-21 at dt) from :func:`load_design`: the shipped file,
    the user cache, or a fresh verified solve."""
    return discretise(load_design(airframe, options, dt), dt, deriv_tau)

"""The run store of every long job: ``manifest.json`` (what the run is, compared on resume,
each differing entry named, before any compilation) and the saved pieces, each written
atomically (temporary file, then rename) with the SHA-256 of its arrays inside it, so a
truncated or altered piece is named in a ``ChunkWarning`` and recomputed.

- ``RunFolder``: a sweep's chunks (``jaxuvms.studies.sweep`` describes the promises it keeps);
- ``PieceStore``: the named stages of ``jaxuvms reproduce``, each a tree of results;
- ``save_npz`` / ``checksum_matches``: the state files of a tuning run
  (``jaxuvms.studies.tuning.state``), which carry their configuration inside and are compared
  field by field on resume.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
import warnings
import zipfile
from pathlib import Path

import jax
import numpy as np


def normalised(doc: dict) -> dict:
    """``doc`` as it reads back from JSON (tuples as lists, keys as strings)."""
    return json.loads(json.dumps(doc))


def manifest_differences(old: dict, new: dict, prefix="") -> list[str]:
    """Each entry (dotted path) that differs between two manifests: ``key: folder has a, this
    run has b``."""
    diffs = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += manifest_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            diffs.append(f"{prefix}{key}: folder has {a!r}, this run has {b!r}")
    return diffs


class ChunkWarning(UserWarning):
    """A saved chunk file that cannot be used as it is: named, then recomputed or checksummed."""


_UNREADABLE = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile)


def chunk_digest(arrays: dict) -> str:
    """SHA-256 of a saved file's arrays (a sweep's chunk, a tuning state): name, dtype, shape
    and bytes of each, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(f"{value.dtype.str}{value.shape}".encode())
        h.update(value.tobytes())
    return h.hexdigest()


class RunFolder:
    """A run's output folder: manifest.json and ``chunks/<group>/chunk_<c>.npz`` (a sweep's
    groups are its controllers), each chunk holding the arrays ``fields``.

    The manifest is written just before the first chunk this run saves, so a run that fails
    earlier (bad draws, a failing compile, Ctrl-C) leaves the folder as it was. A folder whose
    manifest has no chunk beside it holds no results: any sweep may take it (resume or not),
    its manifest replaced when the new sweep saves its first chunk. A folder with chunks is
    continued only with ``resume`` and an identical manifest (``shared``: the processes of one
    split sweep, started together, take the folder without ``resume``).
    """

    def __init__(self, out: Path, doc: dict, resume: bool, shared: bool = False,
                 fields: tuple = ()):
        self.out, self.doc, self.fields = out, doc, tuple(fields)
        self.path = out / "manifest.json"
        has_chunks = any((out / "chunks").glob("*/chunk_*.npz"))
        old = None
        if self.path.exists():
            try:
                old = json.loads(self.path.read_text())
            except (ValueError, UnicodeDecodeError) as exc:
                if has_chunks:
                    raise ValueError(f"out: {self.path}: not valid JSON ({exc}); the chunks "
                                     "beside it cannot be identified: choose another "
                                     "folder") from None
        if has_chunks:
            if old is None:
                raise ValueError(f"out: {out} holds chunk files but no manifest.json, so "
                                 "what they are cannot be told: choose another folder")
            if not (resume or shared):
                raise ValueError(f"out: {out} already holds a sweep (manifest.json); pass "
                                 "resume (--resume) to continue it, or choose another folder")
            diffs = manifest_differences(old.get("identity", {}), normalised(doc))
            if diffs:
                raise ValueError(f"resume: {out} holds a different sweep; differing entries: "
                                 + "; ".join(diffs))
        self._written = has_chunks  # a folder with chunks keeps its (identical) manifest
        self._lock = threading.Lock()

    def chunk_path(self, controller: str, c: int) -> Path:
        return self.out / "chunks" / controller / f"chunk_{c:06d}.npz"

    def save(self, controller: str, c: int, arrays: dict):
        """Write the manifest (before this run's first chunk), then the chunk with its
        SHA-256 inside (``sha256``): temporary file, then rename, so a chunk file is whole
        or absent and its checksum travels with it."""
        with self._lock:
            if not self._written:
                write_manifest(self.path, self.doc)
                self._written = True
        path = self.chunk_path(controller, c)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_npz(path, arrays)

    def load(self, controller: str, c: int, indices: np.ndarray):
        """``(arrays, bad)``: the chunk's arrays, or None when it is absent (``bad`` False) or
        unusable (``bad`` True, after a ``ChunkWarning`` naming the file and why: unreadable,
        not this chunk's members, or its checksum does not match). A chunk without a checksum
        (written before they existed) is used, the zip's CRC-32 having verified its bytes, and
        rewritten with one."""
        path = self.chunk_path(controller, c)
        if not path.exists():
            return None, False
        try:
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
        except _UNREADABLE as exc:
            return self._bad(path, f"unreadable ({type(exc).__name__}: {exc})")
        intact = checksum_matches(arrays)
        stored = arrays.pop("sha256", None)
        if set(arrays) != set(self.fields):
            return self._bad(path, f"holds {sorted(arrays)}, expected {sorted(self.fields)}")
        if intact is False:
            return self._bad(path, "its SHA-256 checksum does not match its contents")
        if not np.array_equal(arrays["indices"], indices) or any(
                arrays[k].shape[:1] != indices.shape for k in self.fields):
            return self._bad(path, f"holds members {arrays['indices']!r}, expected "
                                   f"{indices[0]}..{indices[-1]}")
        if stored is None:
            warnings.warn(f"{path}: no checksum (written before chunks carried one); used as "
                          "it is (its zip CRC-32 checks out) and rewritten with its SHA-256",
                          ChunkWarning, stacklevel=3)
            self.save(controller, c, arrays)
        return arrays, False

    @staticmethod
    def _bad(path: Path, why: str):
        warnings.warn(f"{path}: {why}; to be recomputed", ChunkWarning, stacklevel=4)
        return None, True


def write_manifest(path: Path, identity: dict):
    """Write ``manifest.json``: ``identity`` (what the run is, compared on resume) and ``info``
    (JAX's version and backend, the process's ``XLA_FLAGS``, the time; not compared),
    atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    info = {"jax": jax.__version__, "backend": jax.default_backend(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    atomic_write_text(path, json.dumps({"identity": identity, "info": info}, indent=2) + "\n")


def read_manifest_identity(path: Path) -> dict | None:
    """The ``identity`` of the manifest at ``path``; None when there is none or it is not valid
    JSON (a run store then treats the folder as holding no usable run)."""
    try:
        return json.loads(path.read_text()).get("identity")
    except (OSError, ValueError, UnicodeDecodeError, AttributeError):
        return None


class PieceStore:
    """The run store of a job made of named pieces (``jaxuvms reproduce``'s stages): the
    folder's ``manifest.json`` and ``pieces/<name>.npz``, each piece any tree of dicts, lists,
    arrays and JSON scalars (``save_tree``), written atomically with its SHA-256.

    With ``resume``, a folder whose manifest's identity differs from ``doc`` is refused before
    any work, naming each differing entry; its intact pieces are read back instead of being
    recomputed, and a damaged one (unreadable, checksum wrong) is named in a ``ChunkWarning``
    and recomputed. Without ``resume`` the job starts over: the old pieces are removed when
    the first new one is saved. The manifest is written before the first piece.
    """

    def __init__(self, out: Path, doc: dict, resume: bool):
        self.out, self.doc, self.resume = Path(out), doc, resume
        self.path = self.out / "manifest.json"
        self.pieces = self.out / "pieces"
        self._written = False
        if resume and any(self.pieces.glob("*.npz")):
            old = read_manifest_identity(self.path)
            if old is None:
                raise ValueError(f"resume: {self.out} holds pieces but no readable "
                                 "manifest.json, so what they are cannot be told: run without "
                                 "--resume or choose another folder")
            diffs = manifest_differences(old, normalised(doc))
            if diffs:
                raise ValueError(f"resume: {self.out} holds a different run; differing "
                                 "entries: " + "; ".join(diffs))
            self._written = True

    def piece_path(self, name: str) -> Path:
        return self.pieces / f"{name}.npz"

    def load(self, name: str):
        """The tree saved as piece ``name``; None when absent, not resuming, or damaged (named
        in a ``ChunkWarning``: to be recomputed)."""
        path = self.piece_path(name)
        if not (self.resume and path.exists()):
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except _UNREADABLE as exc:
            return RunFolder._bad(path, f"unreadable ({type(exc).__name__}: {exc})")[0]
        if checksum_matches(arrays) is not True:
            return RunFolder._bad(path, "its SHA-256 checksum is missing or does not match "
                                        "its contents")[0]
        return load_tree(arrays)

    def save(self, name: str, tree):
        """Save piece ``name`` (after the manifest; the first of a fresh run removes the old
        pieces)."""
        if not self._written:
            if self.pieces.exists():
                for old in self.pieces.glob("*.npz"):
                    old.unlink()
            write_manifest(self.path, self.doc)
            self._written = True
        self.pieces.mkdir(parents=True, exist_ok=True)
        save_npz(self.piece_path(name), tree_arrays(tree))


_ARRAY = "__array__"


def tree_arrays(tree) -> dict:
    """``tree`` (dicts with string keys, lists, tuples (read back as lists), NumPy or JAX
    arrays, JSON scalars) as NPZ arrays: ``tree`` (its JSON, each array replaced by
    ``{"__array__": key}``) and the arrays ``a0, a1, ...``, so ``load_tree`` gives back every
    array with its dtype and every float bit for bit."""
    arrays = {}

    def encode(x):
        if isinstance(x, dict):
            if not all(isinstance(k, str) for k in x):
                raise TypeError(f"tree: dict keys must be strings, got {list(x)!r}")
            return {k: encode(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [encode(v) for v in x]
        if x is None or isinstance(x, (bool, int, float, str)):
            return x
        if isinstance(x, np.generic) and x.ndim == 0 and x.dtype.kind in "biuf":
            return x.item()
        key = f"a{len(arrays)}"
        arrays[key] = np.asarray(x)
        return {_ARRAY: key}

    doc = encode(tree)
    return {"tree": np.asarray(json.dumps(doc)), **arrays}


def load_tree(arrays: dict):
    """The tree ``tree_arrays`` stored in ``arrays``."""
    def decode(x):
        if isinstance(x, dict):
            if set(x) == {_ARRAY}:
                return arrays[x[_ARRAY]]
            return {k: decode(v) for k, v in x.items()}
        if isinstance(x, list):
            return [decode(v) for v in x]
        return x

    return decode(json.loads(str(arrays["tree"])))


def save_npz(path: Path, arrays: dict):
    """Write ``arrays`` to ``path`` (NPZ) with their SHA-256 (``chunk_digest``) inside as
    ``sha256``, atomically: a temporary file of this process and thread beside it, then a
    rename, so the file is whole or absent and its checksum travels with it."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp.npz")
    np.savez(tmp, sha256=np.array(chunk_digest(arrays)), **arrays)
    os.replace(tmp, path)


def checksum_matches(arrays: dict) -> bool | None:
    """Whether a file's arrays (as read, ``sha256`` among them) match their stored SHA-256; None
    when the file has none (written before files carried one)."""
    stored = arrays.get("sha256")
    if stored is None:
        return None
    return str(stored) == chunk_digest({k: v for k, v in arrays.items() if k != "sha256"})


def atomic_write_text(path: Path, text: str):
    """Write ``text`` to ``path`` atomically: a temporary file beside it, then a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)

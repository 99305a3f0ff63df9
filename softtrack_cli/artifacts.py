"""HDF5 artifacts: one file per stage, with provenance, atomic writes and staleness checks.

Layout of every artifact (see ``docs/artifacts.md``)::

    /                      attrs: softtrack_schema (int), stage (str), tool_version (str),
                                  tool_build (hash of softtrack's sources),
                                  created (ISO-8601 UTC), config_hash (sha256 hex),
                                  config_sections (JSON text of the config sections used),
                                  content_hash (sha256 hex of everything under /data)
    /provenance/<stage>    attrs: content_hash, path   (one group per upstream artifact)
    /data/...              the stage's payload: datasets, nested groups, sparse matrices

A sparse matrix is a group with ``attrs["sparse_format"] = "csc"`` and datasets ``data``,
``indices``, ``indptr`` (0-based) and ``shape`` -- readable from h5py, and from MATLAB as
``sparse(double(indices)+1, ...)`` after expanding ``indptr`` into column indices.

The *content hash* covers the payload and the config hash but not the creation time, so
re-running a stage on the same inputs gives the same hash: that is what downstream stages
record and compare to decide staleness. An artifact written by other softtrack code (another
``tool_build``: a new release, or an edited checkout) is stale as well: its numbers may not
be what this code computes.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np
import scipy.sparse as sp

from . import __version__
from .errors import ArtifactError

SCHEMA_VERSION = 1

#: Which stage produces which artifact file name, and which stage to run to remake it.
ARTIFACT_FILES: dict[str, str] = {
    "mesh": "mesh.h5",
    "assemble": "model.h5",
    "reduce": "reduced.h5",
    "bound": "bound.h5",
    "tune": "tune.h5",
    "synth-observer": "observer.h5",
    "synth-controller": "controller.h5",
    "certify": "certificate.h5",
    "simulate": "simulation.h5",
}


def source_hash(root: Path) -> str:
    """sha256 (16 hex digits) of the Python sources under ``root``: their relative paths and
    bytes, not their times, so the same sources hash alike on every machine."""
    root = Path(root)
    hasher = hashlib.sha256()
    for source in sorted(root.rglob("*.py")):
        hasher.update(source.relative_to(root).as_posix().encode() + b"\0")
        hasher.update(source.read_bytes() + b"\0")
    return hasher.hexdigest()[:16]


@functools.cache
def tool_build() -> str:
    """Which softtrack code is running: :func:`source_hash` of the package, installed or
    checked out; any change to the code gives another build."""
    return source_hash(Path(__file__).resolve().parent)


def artifact_path(out_dir: Path, stage: str) -> Path:
    """Path of the artifact of ``stage`` in ``out_dir``."""
    return Path(out_dir) / ARTIFACT_FILES[stage]


def canonical_hash(obj: Any) -> str:
    """sha256 of the canonical JSON text of a JSON-able object (sorted keys)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _update_hash(hasher: "hashlib._Hash", key: str, value: Any) -> None:
    hasher.update(key.encode())
    if isinstance(value, np.ndarray) and value.dtype.kind == "O":  # strings: hash the text
        hasher.update(str(value.shape).encode())
        for item in value.ravel():
            hasher.update((item if isinstance(item, bytes) else str(item).encode()) + b"\0")
    elif isinstance(value, np.ndarray):
        hasher.update(str(value.dtype).encode() + str(value.shape).encode())
        hasher.update(np.ascontiguousarray(value).tobytes())
    else:
        hasher.update(repr(value).encode())


def _flatten(payload: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Flatten a nested payload into (path, leaf) pairs, sparse matrices expanded."""
    items: list[tuple[str, Any]] = []
    for key in sorted(payload):
        value = payload[key]
        if "/" in key:
            raise ValueError(f"payload key {key!r} may not contain '/'")
        path = f"{prefix}/{key}" if prefix else key
        if isinstance(value, Mapping):
            items.extend(_flatten(value, path))
        elif sp.issparse(value):
            csc = sp.csc_matrix(value)
            csc.sort_indices()
            items.append((path, _SparseLeaf(csc)))
        else:
            items.append((path, value))
    return items


@dataclass(frozen=True)
class _SparseLeaf:
    matrix: sp.csc_matrix


def _as_storable(value: Any) -> Any:
    if isinstance(value, (str, bytes)):
        return value
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, float, complex, np.number)):
        return value
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, str) for v in value):
            return np.array([v.encode() for v in value], dtype=h5py.string_dtype())
        return np.asarray(value)
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "U":
            return np.array([v.encode() for v in value.ravel()], dtype=h5py.string_dtype())
        return value
    if value is None:
        return "__none__"
    raise TypeError(f"cannot store {type(value).__name__} in an artifact")


@contextmanager
def atomic_target(path: Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside ``path`` that replaces it only when the block succeeds.

    The block writes the yielded path; on normal exit it is renamed over ``path``
    (``os.replace``, atomic on one file system), on an exception it is removed and ``path``
    is left as it was. A reader never sees a half-written file. ``suffix`` lets writers that
    infer the format from the name (matplotlib) see the right extension.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text_atomic(path: Path, text: str) -> None:
    """Write a text file through a temporary file and a rename (its folder is created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_target(path) as tmp:
        tmp.write_text(text)


def write_artifact(
    path: Path,
    stage: str,
    payload: Mapping[str, Any],
    *,
    config_sections: Mapping[str, Any],
    upstream: Mapping[str, "Artifact"] | None = None,
    timings: Mapping[str, float] | None = None,
) -> str:
    """Write a stage's artifact atomically and return its content hash.

    Parameters
    ----------
    path : Path
        Destination file. Written to a temporary file in the same folder, then renamed, so a
        crash or an error never leaves a half-written artifact.
    stage : str
        Producing stage (a key of ``ARTIFACT_FILES``).
    payload : mapping
        Nested dict of numpy arrays, scalars, strings, string lists and scipy sparse matrices.
    config_sections : mapping
        The config sections (as plain dicts) the stage depends on; their hash is recorded.
    upstream : mapping of stage -> Artifact
        The artifacts this one was computed from; their content hashes are recorded.
    timings : mapping of str -> float, optional
        Wall times (s), stored as attributes of ``/timing``; like ``created``, they are not
        part of the content hash.

    Returns
    -------
    content_hash : str
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    upstream = dict(upstream or {})
    config_hash = canonical_hash(dict(config_sections))
    leaves = _flatten(payload)

    hasher = hashlib.sha256()
    hasher.update(f"{SCHEMA_VERSION}|{stage}|{config_hash}".encode())
    for name in sorted(upstream):
        hasher.update(f"|{name}:{upstream[name].content_hash}".encode())
    for key, value in leaves:
        if isinstance(value, _SparseLeaf):
            m = value.matrix
            for part, arr in (("data", m.data), ("indices", m.indices), ("indptr", m.indptr)):
                _update_hash(hasher, f"{key}/{part}", np.asarray(arr))
            _update_hash(hasher, f"{key}/shape", np.asarray(m.shape, dtype=np.int64))
        else:
            stored = _as_storable(value)
            _update_hash(hasher, key, stored if isinstance(stored, np.ndarray) else stored)
    content_hash = hasher.hexdigest()

    with atomic_target(path) as tmp_name, h5py.File(tmp_name, "w") as f:
        f.attrs["softtrack_schema"] = SCHEMA_VERSION
        f.attrs["stage"] = stage
        f.attrs["tool_version"] = __version__
        f.attrs["tool_build"] = tool_build()
        f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        f.attrs["config_hash"] = config_hash
        f.attrs["config_sections"] = json.dumps(
            dict(config_sections), sort_keys=True, default=_json_default
        )
        f.attrs["content_hash"] = content_hash
        timing = f.create_group("timing")
        for name, value in sorted((timings or {}).items()):
            timing.attrs[name] = float(value)
        prov = f.create_group("provenance")
        for name, art in sorted(upstream.items()):
            g = prov.create_group(name)
            g.attrs["content_hash"] = art.content_hash
            g.attrs["path"] = str(art.path)
        data = f.create_group("data")
        for key, value in leaves:
            if isinstance(value, _SparseLeaf):
                g = data.create_group(key)
                g.attrs["sparse_format"] = "csc"
                g.create_dataset("data", data=value.matrix.data)
                g.create_dataset("indices", data=value.matrix.indices.astype(np.int64))
                g.create_dataset("indptr", data=value.matrix.indptr.astype(np.int64))
                g.create_dataset("shape", data=np.asarray(value.matrix.shape, dtype=np.int64))
            else:
                stored = _as_storable(value)
                if isinstance(stored, np.ndarray) and stored.size > 4096:
                    data.create_dataset(key, data=stored, compression="gzip", compression_opts=1)
                else:
                    data.create_dataset(key, data=stored)
    return content_hash


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Artifact:
    """An artifact read from disk: its header and its payload (loaded lazily per key).

    Attributes
    ----------
    path : Path
    stage : str
    content_hash : str
    config_hash : str
    tool_version : str
    tool_build : str
        :func:`tool_build` of the code that wrote it ("" for files that do not record one).
    upstream : dict of str -> str
        Upstream stage -> recorded content hash.
    """

    path: Path
    stage: str
    content_hash: str
    config_hash: str
    tool_version: str
    upstream: dict[str, str]
    tool_build: str = ""

    def read(self, key: str) -> Any:
        """Read one payload entry (``"a/b/c"``): an array, a scalar, a string or a sparse
        CSC matrix."""
        try:
            with h5py.File(self.path, "r") as f:
                node = f["data"][key]
                return _read_node(node)
        except KeyError:
            raise ArtifactError(
                f"{self.path}: entry '{key}' is missing; the file may come from an older "
                f"softtrack; run `softtrack {self.stage}` again"
            ) from None
        except OSError as exc:
            raise ArtifactError(f"{self.path}: cannot read '{key}': {exc}") from None

    def read_all(self) -> dict[str, Any]:
        """Read the whole payload as a nested dict."""
        with h5py.File(self.path, "r") as f:
            return _read_group(f["data"])

    def keys(self) -> list[str]:
        """Top-level payload keys."""
        with h5py.File(self.path, "r") as f:
            return sorted(f["data"].keys())


def _read_node(node: Any) -> Any:
    if isinstance(node, h5py.Group):
        if node.attrs.get("sparse_format") == "csc":
            shape = tuple(int(s) for s in node["shape"][()])
            return sp.csc_matrix((node["data"][()], node["indices"][()], node["indptr"][()]), shape=shape)
        return _read_group(node)
    value = node[()]
    if isinstance(value, bytes):
        value = value.decode()
        return None if value == "__none__" else value
    if isinstance(value, np.ndarray) and value.dtype.kind == "O":
        return [v.decode() if isinstance(v, bytes) else v for v in value.tolist()]
    return value


def _read_group(group: h5py.Group) -> dict[str, Any]:
    return {key: _read_node(group[key]) for key in group.keys()}


def open_artifact(path: Path, expected_stage: str) -> Artifact:
    """Open an artifact and check its kind and schema.

    Raises
    ------
    ArtifactError
        Missing file, not HDF5 / truncated, not a softtrack artifact, wrong stage, or an
        unsupported schema version; the message says which stage to run.
    """
    path = Path(path)
    hint = f"run `softtrack {expected_stage}` first"
    if not path.exists():
        raise ArtifactError(f"{path}: missing artifact of stage '{expected_stage}'; {hint}")
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            if "softtrack_schema" not in attrs or "stage" not in attrs or "data" not in f:
                raise ArtifactError(f"{path}: not a softtrack artifact (no header); {hint}")
            upstream = {
                name: str(g.attrs["content_hash"]) for name, g in f.get("provenance", {}).items()
            }
    except ArtifactError:
        raise
    except (OSError, KeyError) as exc:
        raise ArtifactError(
            f"{path}: unreadable or truncated HDF5 file ({exc.__class__.__name__}); "
            f"delete it and {hint}"
        ) from None
    stage = str(attrs["stage"])
    if stage != expected_stage:
        raise ArtifactError(
            f"{path}: this is an artifact of stage '{stage}', expected one of stage "
            f"'{expected_stage}'; {hint}"
        )
    schema = int(attrs["softtrack_schema"])
    if schema != SCHEMA_VERSION:
        raise ArtifactError(
            f"{path}: artifact schema {schema}, this softtrack reads schema {SCHEMA_VERSION}; "
            f"run `softtrack {expected_stage}` again"
        )
    return Artifact(
        path=path,
        stage=stage,
        content_hash=str(attrs["content_hash"]),
        config_hash=str(attrs["config_hash"]),
        tool_version=str(attrs["tool_version"]),
        upstream=upstream,
        tool_build=str(attrs.get("tool_build", "")),
    )


def staleness(
    artifact: Artifact,
    config_sections: Mapping[str, Any],
    upstream: Mapping[str, Artifact],
) -> str | None:
    """Why ``artifact`` is stale, or ``None`` when it is up to date.

    It is stale when other softtrack code wrote it (:func:`tool_build`), when the config
    sections it was computed from changed, or when an upstream artifact's content hash
    differs from the one it recorded.
    """
    if artifact.tool_build != tool_build():
        return (f"it was written by other softtrack code (version {artifact.tool_version}, build "
                f"{artifact.tool_build or 'not recorded'}; this is {__version__}, build {tool_build()})")
    if artifact.config_hash != canonical_hash(dict(config_sections)):
        sections = ", ".join(sorted(config_sections))
        return f"the config section(s) {sections} changed since it was written"
    for name, art in upstream.items():
        recorded = artifact.upstream.get(name)
        if recorded is None:
            return f"it does not record the '{name}' artifact it depends on"
        if recorded != art.content_hash:
            return f"the '{name}' artifact ({art.path.name}) changed since it was written"
    return None


def require_fresh(
    artifact: Artifact,
    config_sections: Mapping[str, Any],
    upstream: Mapping[str, Artifact],
) -> Artifact:
    """Return ``artifact`` if up to date, else raise an ArtifactError naming the stage to rerun."""
    why = staleness(artifact, config_sections, upstream)
    if why is not None:
        raise ArtifactError(
            f"{artifact.path}: stale artifact of stage '{artifact.stage}': {why}; "
            f"run `softtrack {artifact.stage}` again"
        )
    return artifact

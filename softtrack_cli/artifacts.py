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

The *content hash* covers every group, attribute and dataset under ``/data`` as stored, the
config sections and the upstream hashes, but not the creation time, so re-running a stage on
the same inputs gives the same hash: that is what downstream stages record and compare to
decide staleness. A reader recomputes it from the file, so an artifact edited after it was
written is stale too. An artifact written by other softtrack code (another
``tool_build``: a new release, or an edited checkout) is stale as well: its numbers may not
be what this code computes.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import itertools
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np
import scipy.sparse as sp

from . import __version__
from .errors import ArtifactError, OutputFolderError, ResourceError, StorageError
# which stage writes which file (ARTIFACT_FILES), and the reports run does not make (REPORT_FILES)
from .stage_list import ARTIFACT_FILES, REPORT_FILES

try:
    import fcntl
except ImportError:  # not POSIX: no lock, the writer's pid alone tells a stale temporary file
    fcntl = None

SCHEMA_VERSION = 1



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
    return Path(out_dir) / (ARTIFACT_FILES[stage] if stage in ARTIFACT_FILES else REPORT_FILES[stage])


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


# --------------------------------------------------------------------------------------
# Files: atomic, with the user's umask, and nothing left behind
# --------------------------------------------------------------------------------------

#: A temporary file of :func:`atomic_target`: ``.<target name>.<writer pid>-<8 random>`` and a
#: suffix. The pid and a lock held while writing tell a dead writer's file from a live one's.
_TEMPORARY = re.compile(r"^\.(?P<target>.+)\.(?P<pid>[0-9]+)-[a-z0-9_]{8}(?P<suffix>\.[A-Za-z0-9]+)$")


@functools.cache
def _umask() -> int:
    """The process's umask (read once; setting it back at once leaves it unchanged)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _lock(fd: int) -> None:
    """Hold an exclusive lock on the temporary file while it is written (released by the
    kernel when the writer ends, however it ends)."""
    if fcntl is not None:
        with suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _writer_is_gone(path: Path, pid: int) -> bool:
    """True when the temporary file's writer has ended: its pid is not a live process and
    nobody holds the file's lock."""
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
        return False  # a live process of that pid (or a reused pid: keep the file, to be safe)
    except ProcessLookupError:
        pass
    except PermissionError:
        return False  # alive, another user's
    except OSError:
        return False
    if fcntl is None:
        return True
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False  # still locked: written right now (another machine sharing the folder)
    finally:
        os.close(fd)


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporary files that killed writers left in ``folder`` (a ``kill -9`` or a
    power cut during a write); returns them. A file being written is never touched, and a
    folder that cannot be changed (read-only) is left as it is."""
    folder = Path(folder)
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = _TEMPORARY.match(name)
        if match is None:
            continue
        path = folder / name
        if _writer_is_gone(path, int(match["pid"])):
            with suppress(OSError):
                path.unlink()
                removed.append(path)
    return removed


def prepare_folder(folder: Path, *, create: bool = True) -> Path:
    """Create the artifact folder if needed and check that files can be written into it
    (with ``create=False``: only that it is not a file and lies under no file).

    Raises
    ------
    OutputFolderError
        The folder is a file, lies under a file, or is read-only or not writable (exit 2).
    StorageError
        No room left on its device (exit 1).
    """
    folder = Path(folder)
    if str(folder) == "":
        raise OutputFolderError("the artifact folder is an empty path; give --out a folder (e.g. build/robot)")
    for parent in (folder, *folder.parents):
        if parent.exists() and not parent.is_dir():
            where = "is a file" if parent == folder else f"lies under {parent}, which is a file"
            raise OutputFolderError(f"{folder}: the artifact folder {where}; give --out a folder")
    if not create:
        return folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".write-probe.{os.getpid()}-", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise os_error(exc, folder) from None
    return folder


def os_error(exc: OSError, path: Path) -> Exception:
    """The softtrack error for an operating-system error met writing ``path`` (a file or the
    artifact folder); errors that are not about writing are returned as they are."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    code = exc.errno
    if code in (errno.ENOSPC, errno.EDQUOT):
        try:
            free = f"{shutil.disk_usage(folder).free / 2**20:.1f} MB free"
        except OSError:
            free = "free space unknown"
        what = "the disk quota is exceeded" if code == errno.EDQUOT else "no space left on the device"
        return StorageError(f"{path}: cannot write: {what} ({folder}: {free}); free some space and run again "
                            "(the previous file, if any, is kept)")
    if code == errno.EFBIG:
        return StorageError(f"{path}: cannot write: the file-size limit of this process is reached (ulimit -f); "
                            "raise it and run again (the previous file, if any, is kept)")
    if code == errno.EROFS:
        return OutputFolderError(f"{folder}: the artifact folder is on a read-only file system; give --out a "
                                 "writable folder")
    if code in (errno.EACCES, errno.EPERM):
        return OutputFolderError(f"{folder}: this user may not write into the artifact folder; give --out a "
                                 "writable folder")
    if code in (errno.ENOTDIR, errno.EEXIST):
        return OutputFolderError(f"{folder}: the artifact folder is not a folder (a file is in its path); give "
                                 "--out a folder")
    if code in (errno.EIO, errno.ENAMETOOLONG):
        return StorageError(f"{path}: cannot write: {exc.strerror or exc}")
    return exc


@contextmanager
def atomic_target(path: Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside ``path`` that replaces it only when the block succeeds.

    The block writes the yielded path; on normal exit it is renamed over ``path``
    (``os.replace``, atomic on one file system), on an exception (a full disk, Ctrl-C,
    SIGTERM) it is removed and ``path`` is left as it was. A reader never sees a half-written
    file. The file gets the permissions of any new file (``0666`` less the umask). A worker
    whose parent has ended renames nothing (:func:`softtrack_cli.processes.orphaned`); a
    temporary file that a killed writer leaves is removed by the next run
    (:func:`remove_stale_temporaries`). ``suffix`` lets writers that infer the format from
    the name (matplotlib) see the right extension.

    Raises
    ------
    StorageError, OutputFolderError
        Writing failed for want of room, or the folder cannot be written.
    """
    from .processes import orphaned

    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}-", suffix=suffix, dir=path.parent)
    except OSError as exc:
        raise os_error(exc, path) from None
    failure: OSError | None = None
    try:
        _lock(fd)
        os.fchmod(fd, 0o666 & ~_umask())
        yield Path(tmp)
        if orphaned():
            raise ResourceError(f"{path}: not written: the softtrack run that started this worker has ended")
        os.replace(tmp, path)
    except OSError as exc:
        failure = exc
        raise
    finally:
        with suppress(OSError):
            os.unlink(tmp)
        os.close(fd)
        if failure is not None:  # mapped once the temporary file is gone (the free space is then true)
            mapped = os_error(failure, path)
            if mapped is not failure:
                raise mapped from None


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` through a temporary file and a rename, synced to the disk first (a full
    disk is an error here, not a truncated file later)."""
    with atomic_target(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_text_atomic(path: Path, text: str) -> None:
    """Write a UTF-8 text file through a temporary file and a rename (its folder is created)."""
    path = Path(path)
    prepare_folder(path.parent)
    write_bytes_atomic(path, text.encode())


def _hash_header(hasher: "hashlib._Hash", stage: str, config_hash: str, config_text: str,
                 upstream: Mapping[str, str]) -> None:
    hasher.update(f"{SCHEMA_VERSION}|{stage}|{config_hash}|{config_text}".encode())
    for name in sorted(upstream):
        hasher.update(f"|{name}:{upstream[name]}".encode())


def _hash_tree(hasher: "hashlib._Hash", group: h5py.Group, prefix: str = "") -> None:
    """Feed every group, attribute and dataset under ``group`` to ``hasher``, as stored: its
    path, dtype, shape and bytes (strings as their bytes), in sorted order."""
    for key in sorted(group.keys()):
        node = group[key]
        path = f"{prefix}/{key}"
        attrs = "".join(f"|{name}={node.attrs[name]!s}" for name in sorted(node.attrs))
        if isinstance(node, h5py.Group):
            hasher.update(f"G{path}{attrs}\0".encode())
            _hash_tree(hasher, node, path)
            continue
        value = node[()]
        hasher.update(f"D{path}|{node.dtype.str}|{node.shape}{attrs}\0".encode())
        if isinstance(value, bytes):
            hasher.update(value)
        elif isinstance(value, np.ndarray) and value.dtype.kind == "O":
            for item in value.ravel():
                hasher.update((item if isinstance(item, bytes) else str(item).encode()) + b"\0")
        else:
            hasher.update(np.ascontiguousarray(value).tobytes())
        hasher.update(b"\0")


def _content_hash(f: h5py.File) -> str:
    """The content hash of an open artifact, from what it stores (module docstring)."""
    hasher = hashlib.sha256()
    upstream = {name: str(g.attrs["content_hash"]) for name, g in f.get("provenance", {}).items()}
    _hash_header(hasher, str(f.attrs["stage"]), str(f.attrs["config_hash"]), str(f.attrs["config_sections"]), upstream)
    _hash_tree(hasher, f["data"])
    return hasher.hexdigest()


_images = itertools.count()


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

    The HDF5 file is built in memory and written to the disk in one piece (HDF5 writing
    straight to a full disk crashes the process when it closes the file), through a temporary
    file and a rename, so a crash, a full disk or an error never leaves a half-written
    artifact.

    Parameters
    ----------
    path : Path
        Destination file (its folder is created).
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

    Raises
    ------
    StorageError, OutputFolderError
        The disk is full, or the folder cannot be written; the previous file is kept.
    """
    path = Path(path)
    prepare_folder(path.parent)
    upstream = dict(upstream or {})
    config_hash = canonical_hash(dict(config_sections))
    config_text = json.dumps(dict(config_sections), sort_keys=True, default=_json_default)
    leaves = _flatten(payload)

    name = f"softtrack-{os.getpid()}-{next(_images)}-{path.name}"  # in memory only
    with h5py.File(name, "w", driver="core", backing_store=False) as f:
        f.attrs["softtrack_schema"] = SCHEMA_VERSION
        f.attrs["stage"] = stage
        f.attrs["tool_version"] = __version__
        f.attrs["tool_build"] = tool_build()
        f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        f.attrs["config_hash"] = config_hash
        f.attrs["config_sections"] = config_text
        timing = f.create_group("timing")
        for key, value in sorted((timings or {}).items()):
            timing.attrs[key] = float(value)
        prov = f.create_group("provenance")
        for up, art in sorted(upstream.items()):
            g = prov.create_group(up)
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
        content_hash = _content_hash(f)
        f.attrs["content_hash"] = content_hash
        f.flush()
        image = f.id.get_file_image()
    write_bytes_atomic(path, image)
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
    #: The content hash recomputed from the stored datasets (None: not verified); it differs
    #: from ``content_hash`` when the file was edited after it was written.
    stored_hash: str | None = None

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


#: Content hashes recomputed in this process, by (path, device, inode, size, mtime): a file
#: is hashed again only once it changed.
_verified: dict[tuple, str] = {}


def _stored_hash(path: Path, f: h5py.File) -> str:
    st = os.stat(path)
    key = (str(Path(path).resolve()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _verified:
        _verified[key] = _content_hash(f)
    return _verified[key]


def open_artifact(path: Path, expected_stage: str, *, verify: bool = True) -> Artifact:
    """Open an artifact and check its kind and schema.

    With ``verify`` (the default) the content hash is recomputed from the stored datasets
    (``Artifact.stored_hash``), so that :func:`staleness` finds a file edited after it was
    written; each file is hashed once per process until it changes.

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
            stored = (_stored_hash(path, f) if verify and str(attrs["stage"]) == expected_stage
                      and int(attrs["softtrack_schema"]) == SCHEMA_VERSION else None)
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
        stored_hash=stored,
    )


def staleness(
    artifact: Artifact,
    config_sections: Mapping[str, Any],
    upstream: Mapping[str, Artifact],
) -> str | None:
    """Why ``artifact`` is stale, or ``None`` when it is up to date.

    It is stale when its datasets were edited after it was written (they no longer give its
    content hash), when other softtrack code wrote it (:func:`tool_build`), when the config
    sections it was computed from changed, or when an upstream artifact's content hash
    differs from the one it recorded.
    """
    if artifact.stored_hash is not None and artifact.stored_hash != artifact.content_hash:
        return ("its content was changed after it was written (the stored datasets no longer give its "
                "recorded content hash)")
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

"""Regenerated gains and certificate against committed ones (``softtrack run --check DIR``).

A design committed to a repository (``DIR/gains.yaml``, ``DIR/certificate.yaml`` and the
controller bundle ``DIR/controller_bundle.json``, what goes on the robot) is checked in CI by
regenerating the pipeline and comparing, entry by entry, within the tolerances of the
config's ``check`` section (docs/ci.md):

- a matrix (a list of lists of numbers) by its relative change in the Frobenius norm,
  ``‖new − old‖_F / ‖old‖_F``; a scalar by ``|new − old| / |old|``. An entry that is
  exactly zero in the committed file passes only if it is exactly zero again; NaN matches
  NaN and an infinity the same infinity;
- a verdict, a boolean, an integer (orders, q_d, state counts), a name or ``null``
  exactly;
- an entry present in one file only, or a matrix whose shape changed, is a failure,
  reported as such (never an exception).

What legitimately differs between two honest runs is ignored: the tool version, the
provenance hashes (they hash every upstream payload bit for bit), free-text explanations,
and the numerical diagnostics of how a proof went (eigenvalue margins of the re-checks,
eigenvector shares, ARPACK residuals): their outcome is compared through ``proved``,
``certified``, ``verified`` and the verdict.

This module only loads, compares and copies files; it never prints and never exits.
"""

from __future__ import annotations

import fnmatch
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .artifacts import atomic_target
from .config import CheckSection
from .errors import ArtifactError, InputError, SofttrackError

#: The committed files, by name (what ``synth-controller``, ``certify`` and ``export`` write).
GAINS_FILE = "gains.yaml"
CERTIFICATE_FILE = "certificate.yaml"
BUNDLE_FILE = "controller_bundle.json"
CHECKED_FILES = (GAINS_FILE, CERTIFICATE_FILE, BUNDLE_FILE)
#: The artifact each checked file is a side file of, and the stage that writes it.
SOURCE_STAGE = {GAINS_FILE: "synth-controller", CERTIFICATE_FILE: "certify", BUNDLE_FILE: "export"}

#: Entries (dotted paths, ``*`` matches one key) that legitimately differ between runs.
IGNORED: dict[str, tuple[str, ...]] = {
    # the version string and the upstream hashes change with any tool upgrade, and the
    # hashes with any last-bit change of an upstream payload; the gains themselves are compared
    GAINS_FILE: ("_about", "tool_version", "provenance"),
    CERTIFICATE_FILE: (
        "tool_version", "provenance",
        "reasons", "iss.reason", "iss.covers",  # free text; the verdict and booleans carry it
        "iss.checks",  # eigenvalue margins of the re-checks; a tight normalisation sits at 0 by design
        "full_order.*.plant_share", "full_order.*.controller_share",  # eigenvector shares: ill-conditioned
        "full_order.*.residual",  # ARPACK residual, at rounding level
    ),
    # the bundle repeats the gains and the verdict (compared); its version, upstream hashes and
    # header text change with any tool upgrade
    BUNDLE_FILE: ("_about", "softtrack_version", "provenance"),
}

#: Which tolerance of the ``check`` section a numeric entry uses: the first matching
#: pattern, else the file's default (last entry, pattern "*").
TOLERANCE_OF: dict[str, tuple[tuple[str, str], ...]] = {
    GAINS_FILE: (("*", "gains_rtol"),),
    CERTIFICATE_FILE: (("full_order.*.spectral_radius", "spectral_radius_rtol"), ("*", "iss_rtol")),
    BUNDLE_FILE: (("*", "gains_rtol"),),
}

#: Characters of a non-numeric value shown in the diff before it is cut.
SHOWN_CHARS = 16


class CheckDrift(SofttrackError):
    """Regenerated gains or certificate differ from the committed ones beyond tolerance
    (exit 4: not a crash, a design that changed)."""

    exit_code = 4


@dataclass(frozen=True)
class EntryComparison:
    """One compared entry.

    Attributes
    ----------
    file : str
        ``"gains.yaml"`` or ``"certificate.yaml"``.
    key : str
        Dotted path of the entry (``"controller.L"``, ``"iss.gamma"``).
    committed, regenerated : str
        The values as shown: a scalar, a matrix's Frobenius norm and its shape
        (``"23.59 (4×8)"``), a verdict.
    relative_change : float or None
        ``‖new − old‖_F / ‖old‖_F`` (dimensionless); None for an exact comparison or when
        the shapes differ.
    tolerance : float or None
        The relative tolerance applied; None for an exact comparison.
    passed : bool
    note : str
        Why an entry failed when the numbers do not say it (shape change, missing entry).
    """

    file: str
    key: str
    committed: str
    regenerated: str
    relative_change: float | None
    tolerance: float | None
    passed: bool
    note: str = ""


@dataclass(frozen=True)
class CheckResult:
    """Every compared entry of both files.

    Attributes
    ----------
    entries : tuple of EntryComparison
    committed_dir, regenerated_dir : Path
    certified : bool or None
        The regenerated certificate's ``certified_for_robot`` (None if absent).
    """

    entries: tuple[EntryComparison, ...]
    committed_dir: Path
    regenerated_dir: Path
    certified: bool | None

    @property
    def failures(self) -> tuple[EntryComparison, ...]:
        """The entries beyond tolerance, missing, reshaped or changed."""
        return tuple(e for e in self.entries if not e.passed)

    @property
    def passed(self) -> bool:
        """True when every entry is within tolerance."""
        return not self.failures

    def table_rows(self) -> list[list[str]]:
        """Rows ``[file, entry, committed, regenerated, relative change, tolerance, verdict]``."""
        rows = []
        for e in self.entries:
            if e.relative_change is None:
                change = e.note or "—"
            else:
                change = "0" if e.relative_change == 0 else f"{e.relative_change:.1e}"
            tol = "exact" if e.tolerance is None else f"{e.tolerance:g}"
            rows.append([e.file, e.key, e.committed, e.regenerated, change, tol, "pass" if e.passed else "FAIL"])
        return rows

    def describe_failures(self, limit: int = 5) -> str:
        """One line naming the first failing entries and why (for an error message)."""
        parts = []
        for e in self.failures[:limit]:
            if e.relative_change is not None and e.tolerance is not None:
                why = f"relative change {e.relative_change:.2e} > {e.tolerance:g}"
            elif e.note:
                why = e.note
            else:
                why = f"{e.committed} → {e.regenerated}"
            parts.append(f"{e.file}: {e.key} ({why})")
        more = len(self.failures) - limit
        return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------


def load_document(path: Path, role: str) -> dict[str, Any]:
    """Read a gains or certificate file (JSON or YAML text) as a mapping.

    Parameters
    ----------
    path : Path
    role : str
        What the file is, for messages (``"committed gains file"``).

    Raises
    ------
    InputError
        Missing, unreadable, not JSON/YAML, or not a mapping; the message names the file.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {role} not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the {role}: {exc}") from None
    try:
        data = json.loads(text)  # gains.yaml is JSON (NaN and Infinity included)
    except ValueError:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            raise InputError(f"{path}: the {role} is not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: the {role} must be a mapping, got {type(data).__name__}")
    return data


def require_committed(committed_dir: Path) -> None:
    """Check that ``committed_dir`` holds both committed files, before any work is done.

    Raises
    ------
    InputError
        The folder or one of the files is missing (the message says how to create them).
    """
    committed_dir = Path(committed_dir)
    hint = f"create them with `softtrack run CONFIG --check {committed_dir} --update`"
    if not committed_dir.is_dir():
        raise InputError(f"{committed_dir}: --check folder not found; {hint}")
    for name in CHECKED_FILES:
        if not (committed_dir / name).is_file():
            raise InputError(f"{committed_dir / name}: committed {name} not found (--check {committed_dir}); {hint}")


def load_committed(committed_dir: Path) -> tuple[dict[str, Any], ...]:
    """The committed files of ``committed_dir``, in the order of :data:`CHECKED_FILES`.

    Raises
    ------
    InputError
        The folder or a file is missing, unreadable or not a mapping (located).
    """
    require_committed(committed_dir)
    return tuple(load_document(Path(committed_dir) / name, f"committed {name}") for name in CHECKED_FILES)


def load_regenerated(out_dir: Path) -> tuple[dict[str, Any], ...]:
    """The regenerated files, checked to belong to the artifacts beside them.

    ``gains.yaml``, ``certificate.yaml`` and ``controller_bundle.json`` are side files of
    ``controller.h5``, ``certificate.h5`` and ``export.h5``; a file left over from another
    run (or edited by hand) would make the comparison meaningless, so its recorded
    provenance (gains) or its text (certificate, bundle) must match the artifact.

    Returns
    -------
    tuple of dict
        In the order of :data:`CHECKED_FILES`.

    Raises
    ------
    ArtifactError
        A file is missing or out of step with its artifact (rerun with ``--force``).
    """
    from .artifacts import artifact_path, open_artifact

    out_dir = Path(out_dir)
    arts = {name: open_artifact(artifact_path(out_dir, stage), stage) for name, stage in SOURCE_STAGE.items()}
    docs = []
    for name in CHECKED_FILES:
        path, art = out_dir / name, arts[name]
        if not path.is_file():
            raise ArtifactError(f"{path}: regenerated {name} not found beside {art.path.name}; "
                                f"rerun with --force to rewrite it")
        try:
            docs.append(load_document(path, f"regenerated {name}"))
        except InputError as exc:
            raise ArtifactError(f"{exc}; rerun with --force to rewrite it") from None
    controller, certificate, export = arts[GAINS_FILE], arts[CERTIFICATE_FILE], arts[BUNDLE_FILE]
    if docs[0].get("provenance") != dict(controller.upstream):
        raise ArtifactError(f"{out_dir / GAINS_FILE}: does not belong to {controller.path.name} "
                            "(its provenance differs); rerun with --force to rewrite it")
    if (out_dir / CERTIFICATE_FILE).read_text() != certificate.read("record_yaml"):
        raise ArtifactError(f"{out_dir / CERTIFICATE_FILE}: differs from the record in "
                            f"{certificate.path.name}; rerun with --force to rewrite it")
    if (out_dir / BUNDLE_FILE).read_text() != export.read("bundle_json"):
        raise ArtifactError(f"{out_dir / BUNDLE_FILE}: differs from the bundle in "
                            f"{export.path.name}; rerun with --force to rewrite it")
    return tuple(docs)


# --------------------------------------------------------------------------------------
# Comparing
# --------------------------------------------------------------------------------------


def _ignored(file: str, key: str) -> bool:
    return any(fnmatch.fnmatchcase(key, pattern) for pattern in IGNORED.get(file, ()))


def _tolerance(file: str, key: str, tolerances: CheckSection) -> float:
    for pattern, name in TOLERANCE_OF[file]:
        if fnmatch.fnmatchcase(key, pattern):
            return float(getattr(tolerances, name))
    raise KeyError(file)  # pragma: no cover  (every table ends with "*")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numeric(value: Any) -> np.ndarray | None:
    """A float array for a number or a (nested, rectangular) list of numbers, else None."""
    if _is_number(value):
        return np.asarray(float(value))
    if not isinstance(value, list) or not value:
        return None
    flat: list[Any] = []
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, list):
            stack.extend(item)
        else:
            flat.append(item)
    if not all(_is_number(x) for x in flat):
        return None
    try:
        return np.asarray(value, dtype=float)
    except ValueError:  # ragged
        return None


def _show(value: Any, array: np.ndarray | None) -> str:
    if array is not None and array.ndim == 0:
        return f"{float(array):.5g}"
    if array is not None:
        finite = np.where(np.isfinite(array), array, 0.0)
        return f"{np.linalg.norm(finite):.5g} ({'×'.join(str(s) for s in array.shape)})"
    text = "null" if value is None else json.dumps(value, ensure_ascii=False) if not isinstance(value, str) else value
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 1] + "…"


def relative_change(old: np.ndarray, new: np.ndarray) -> float:
    """``‖new − old‖_F / ‖old‖_F`` of two arrays of one shape (dimensionless).

    NaN matching NaN and an infinity matching the same infinity count as no change; an
    unmatched non-finite entry is an infinite change. When ``old`` is exactly zero the
    change is 0 if ``new`` is exactly zero too, else infinite.
    """
    old, new = np.asarray(old, dtype=float), np.asarray(new, dtype=float)
    same = (np.isnan(old) & np.isnan(new)) | (np.isinf(old) & (old == new))
    finite = np.isfinite(old) & np.isfinite(new)
    if np.any(~same & ~finite):
        return math.inf
    ref = np.where(finite, old, 0.0)
    diff = np.where(finite, new, 0.0) - ref  # non-finite entries matched above: no change
    if not np.any(diff):
        return 0.0
    if not np.any(ref):
        return math.inf
    unit = max(np.abs(diff).max(), np.abs(ref).max())  # scaled so that tiny entries do not underflow
    return float(np.linalg.norm(diff / unit) / np.linalg.norm(ref / unit))


def compare_entry(file: str, key: str, old: Any, new: Any, rtol: float) -> EntryComparison:
    """Compare one leaf entry: numbers and matrices within ``rtol``, anything else exactly.

    Parameters
    ----------
    file, key : str
        Where the entry is (for the report).
    old, new : JSON values
        Committed and regenerated values.
    rtol : float
        Relative tolerance for numeric entries (dimensionless).
    """
    a, b = _numeric(old), _numeric(new)
    shown = dict(file=file, key=key, committed=_show(old, a), regenerated=_show(new, b))
    integers = isinstance(old, int) and isinstance(new, int)  # orders, q_d, state counts
    if a is None or b is None or integers:
        return EntryComparison(**shown, relative_change=None, tolerance=None, passed=bool(old == new))
    if a.shape != b.shape:
        return EntryComparison(**shown, relative_change=None, tolerance=rtol, passed=False,
                               note=f"shape {a.shape} → {b.shape}")
    change = relative_change(a, b)
    return EntryComparison(**shown, relative_change=change, tolerance=rtol, passed=bool(change <= rtol))


def compare_documents(file: str, committed: Mapping[str, Any], regenerated: Mapping[str, Any],
                      tolerances: CheckSection) -> list[EntryComparison]:
    """Compare two gains files or two certificates entry by entry.

    Parameters
    ----------
    file : {"gains.yaml", "certificate.yaml", "controller_bundle.json"}
        Which kind of document: it picks the ignored entries and the tolerances.
    committed, regenerated : mapping
        The loaded documents.
    tolerances : CheckSection
        The config's ``check`` section.

    Returns
    -------
    list of EntryComparison
        One per leaf entry (sorted by key), entries present on one side only included as
        failures.
    """
    out: list[EntryComparison] = []

    def walk(old: Any, new: Any, key: str) -> None:
        if isinstance(old, Mapping) and isinstance(new, Mapping):
            for name in sorted(set(old) | set(new), key=str):
                sub = f"{key}.{name}" if key else str(name)
                if _ignored(file, sub):
                    continue
                if name not in old or name not in new:
                    value = new.get(name) if name not in old else old[name]
                    side = "committed" if name not in old else "regenerated"
                    out.append(EntryComparison(
                        file=file, key=sub,
                        committed="(absent)" if name not in old else _show(value, _numeric(value)),
                        regenerated="(absent)" if name not in new else _show(value, _numeric(value)),
                        relative_change=None, tolerance=None, passed=False, note=f"not in the {side} file"))
                    continue
                walk(old[name], new[name], sub)
            return
        out.append(compare_entry(file, key, old, new, _tolerance(file, key, tolerances)))

    walk(committed, regenerated, "")
    return out


def compare_dirs(committed_dir: Path, regenerated_dir: Path, tolerances: CheckSection) -> CheckResult:
    """Load and compare the files of ``committed_dir`` with the regenerated ones.

    Parameters
    ----------
    committed_dir : Path
        Holds the committed files (:data:`CHECKED_FILES`).
    regenerated_dir : Path
        The artifact folder of the run (with ``controller.h5``, ``certificate.h5`` and
        ``export.h5``).
    tolerances : CheckSection

    Raises
    ------
    InputError
        A committed file is missing or unreadable.
    ArtifactError
        A regenerated file is missing or out of step with its artifact.
    """
    committed = load_committed(committed_dir)
    regenerated = load_regenerated(regenerated_dir)
    entries: list[EntryComparison] = []
    for name, old, new in zip(CHECKED_FILES, committed, regenerated):
        entries += compare_documents(name, old, new, tolerances)
    certified = regenerated[1].get("certified_for_robot")
    return CheckResult(entries=tuple(entries), committed_dir=Path(committed_dir),
                       regenerated_dir=Path(regenerated_dir),
                       certified=None if certified is None else bool(certified))


def accept(regenerated_dir: Path, committed_dir: Path, names: Sequence[str] = CHECKED_FILES) -> list[Path]:
    """Copy the regenerated files into ``committed_dir`` (created if needed), each atomically.

    Returns
    -------
    list of Path
        The files written.
    """
    committed_dir = Path(committed_dir)
    committed_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in names:
        target = committed_dir / name
        with atomic_target(target) as tmp:
            shutil.copyfile(Path(regenerated_dir) / name, tmp)
        written.append(target)
    return written

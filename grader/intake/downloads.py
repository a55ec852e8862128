"""Turn what a TA downloads into submissions: notebooks, folders, zips and LMS exports.

:func:`collect` accepts any mix of notebooks, folders and ``.zip`` files. A
zip is extracted safely into ``work_dir`` (see :func:`grader.intake.archives.safe_extract`); a
folder is read where it is. Each zip or folder is then read as one of these
layouts, detected automatically (``lms="auto"``) or named:

``canvas``
    Canvas's "Download Submissions" ``submissions.zip``: a flat list of files
    named ``<name>_<user id>_<attachment id>_<file name>``, with ``LATE_``
    before the user id when Canvas marked the submission late
    (``smithjane_LATE_123456_7890123_hw1.ipynb``). ``<name>`` is the
    student's last and first name as Canvas spells it (``smithjane``, or
    ``smith_jane``). The student id is the Canvas user id (the ``ID`` column of
    a Canvas gradebook export). The file name carries no submission time.
``moodle``
    Moodle's "Download all submissions" zip: one folder per student,
    ``<Full Name>_<id>_assignsubmission_file_/<file>`` (or, without "download
    submissions in folders", files named ``<Full Name>_<id>_assignsubmission_file_<file>``).
    The student id is that number (the participant id). No submission time.
``gradescope``
    Gradescope's "Export Submissions": ``assignment_<id>_export/`` holding
    ``submission_metadata.yml`` and one folder per submission,
    ``submission_<id>/``. The metadata maps each folder to its
    ``:submitters:`` (``:name:``, ``:sid:``, ``:email:``) and ``:created_at:``
    (the submission time). The student id is the submitter's ``sid``, else
    their email; a group submission counts for each submitter.
``plain``
    Anything else: every ``.ipynb`` is a submission whose student id comes
    from its file name (:func:`grader.course.notebook.unique_ids`).

Zips written by ``rlgrade submit`` (a notebook and its ``manifest.json``) are
read wherever they are: passed on the command line, in a folder, or as the
file a student uploaded to an LMS. Their notebook is extracted and graded;
the student id is the LMS's where there is one, else the manifest's (the
``--student`` the student gave), else the zip's name. When the LMS and the
manifest disagree, the result carries a note saying so.

Student ids are sanitised (:func:`grader.course.notebook.sanitize_student_id`).
When one student has several submissions, all are returned, oldest first; the
latest counts (by submission time, else the LMS's submission or attachment id,
else the file's modification time) and the others carry
``meta["superseded"] = True``. Within one submission a notebook is preferred
to other files (a PDF export beside it, say) and, given ``notebook_name``, a
notebook of that name to other notebooks; a submission with no notebook at
all is still returned, so that the student gets a clear "this is not a
notebook" result instead of silently nothing.

``Submission.meta`` keys: ``lms`` (the layout), ``source`` (the zip, folder or
file it came from), ``attempt`` and ``attempts`` (1-based order among the
student's submissions, and their number), ``superseded``, and where known
``name``, ``email``, ``submission_id``, ``late`` (Canvas's marker), ``group``
(every student id of a group submission), ``ignored_files`` and ``note``.
"""

from __future__ import annotations

import datetime as dt
import difflib
import json
import os
import re
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from grader.core.errors import NotebookError, UsageError
from grader.course.notebook import file_sha256, sanitize_student_id, unique_ids
from grader.intake.archives import (
    EXTRACTED_FROM,
    MAX_FILES,
    MAX_TOTAL_BYTES,
    extraction_dir,
    safe_extract,
    scan,
    skipped,
)
from grader.intake.submission_zip import MANIFEST_NAME, read_submission_zip
from grader.intake.submissions import Submission
from grader.intake.yaml_subset import parse_yaml_subset

__all__ = ["LMS_FORMATS", "collect", "detect_format"]

LMS_FORMATS = ("auto", "canvas", "moodle", "gradescope", "plain")
"""Default cap on the bytes one zip may expand to (zip bombs)."""
"""Default cap on the files one zip may hold."""

_METADATA = "submission_metadata.yml"

# lastname_firstname[_LATE]_<user id>_<attachment id>_<file>; the name is matched lazily, so the
# first "_<digits>_<digits>_" after it (and an optional LATE_) separates the ids from the file name.
_CANVAS_RE = re.compile(r"^(?P<name>.+?)_(?:(?P<late>LATE)_)?(?P<user>\d+)_(?P<sub>\d+)_(?P<file>.+)$")
_MOODLE_RE = re.compile(r"^(?P<name>.+)_(?P<id>\d+)_assignsubmission_(?P<plugin>[a-z]+)_(?P<rest>.*)$")
_CANVAS_COPY_RE = re.compile(r"-\d+$")  # Canvas renames a re-uploaded hw1.ipynb to hw1-1.ipynb
_TIME_RE = re.compile(
    r"^(?P<date>\d{4}-\d{2}-\d{2})[T ](?P<time>\d{2}:\d{2}(?::\d{2})?)(?P<frac>\.\d+)?"
    r"\s*(?P<tz>Z|UTC|[+-]\d{2}:?\d{2})?$"
)


@dataclass
class _Unit:
    """One submission as the layout describes it, before choosing its file."""

    student: str
    files: list[Path]
    source: str
    submitted_at: str | None = None
    submission_id: int | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    per_file: bool = False
    """One file is one submission (Canvas): a student's PDF beside their notebook is another "submission"."""
    chosen: Path = Path()
    ignored: list[Path] = field(default_factory=list)


def collect(paths: Sequence[Path], work_dir: Path, *, lms: str = "auto", notebook_name: str | None = None,
            max_total_bytes: int = MAX_TOTAL_BYTES, max_files: int = MAX_FILES) -> list[Submission]:
    """Expand notebooks, folders, zips and LMS exports into submissions.

    Args:
        paths: what the TA passed on the command line.
        work_dir: where zips are extracted (one new folder per zip; a folder
            left by an earlier run for the same zip is replaced).
        lms: ``auto``, ``canvas``, ``moodle``, ``gradescope`` or ``plain``.
            ``auto`` reads each zip or folder as the layout it matches and a
            single notebook as ``plain``; a named layout applies to every input.
        notebook_name: the notebook students were asked to submit (``a1_math.ipynb``):
            preferred over other notebooks in one student's submission.
        max_total_bytes: cap on what one zip may expand to.
        max_files: cap on the files one zip may hold.

    Returns:
        Every submission, sorted by student, each student's oldest first.

    Raises:
        UsageError: a missing path, an unknown layout, an unsafe or damaged
            zip, files that do not follow the named layout, or no submission at all.
    """
    if lms not in LMS_FORMATS:
        close = difflib.get_close_matches(str(lms), LMS_FORMATS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise UsageError(f"unknown LMS format {lms!r}{hint} (choose from {', '.join(LMS_FORMATS)})")
    units: list[_Unit] = []
    plain: list[tuple[Path, str]] = []
    used_dirs: set[str] = set()
    for raw in paths:
        path = Path(raw)
        if path.is_file() and path.suffix.lower() == ".zip" and lms in ("auto", "plain") and _is_submit_zip(path):
            units.append(_submit_zip_unit(path, Path(work_dir), used_dirs, str(path)))
            continue
        if path.is_file() and path.suffix.lower() == ".zip":
            root = extraction_dir(Path(work_dir), path, used_dirs)
            rels = safe_extract(path, root, max_total_bytes=max_total_bytes, max_files=max_files)
        elif path.is_dir():
            root = path
            rels = scan(path)
        elif path.is_file():
            if lms in ("auto", "plain"):
                plain.append((path, str(path)))
                continue
            root, rels = path.parent, [PurePosixPath(path.name)]
        else:
            raise UsageError(f"no such file or folder: {path}")
        root, rels = _unwrap(root, rels)
        fmt = detect_format(rels) if lms == "auto" else lms
        if fmt == "plain":
            plain.extend((root / rel, str(path)) for rel in rels if rel.suffix.lower() == ".ipynb")
            units.extend(_submit_zip_unit(root / rel, Path(work_dir), used_dirs, str(path)) for rel in rels
                         if rel.suffix.lower() == ".zip" and _is_submit_zip(root / rel))
        else:
            found = _PARSERS[fmt](root, rels, str(path))
            for unit in found:
                _open_submit_zips(unit, Path(work_dir), used_dirs, fmt)
            units.extend(found)
    subs = _submissions(units, notebook_name) + _plain(plain)
    if not subs:
        raise UsageError("no notebooks to grade in " + ", ".join(str(p) for p in paths))
    return sorted(subs, key=lambda s: (s.student.casefold(), s.student, s.meta.get("attempt", 1), str(s.path)))


# --------------------------------------------------------------------- zips written by `rlgrade submit`


def _is_submit_zip(path: Path) -> bool:
    """A zip holding a ``manifest.json`` of ``rlgrade submit`` (checked without extracting anything)."""

    try:
        with zipfile.ZipFile(path) as zf:
            if MANIFEST_NAME not in zf.namelist():
                return False
            info = zf.getinfo(MANIFEST_NAME)
            if info.file_size > 1 << 20:
                return False
            manifest = json.loads(zf.read(MANIFEST_NAME))
    except (OSError, ValueError, zipfile.BadZipFile, KeyError):
        return False
    return isinstance(manifest, dict) and "notebook" in manifest and "sha256" in manifest


def _extract_submit_zip(path: Path, work_dir: Path, used: set[str]) -> tuple[Path, dict[str, Any]]:
    """The notebook of a submit zip, written into a new folder of ``work_dir``, and the zip's manifest."""

    try:
        name, data, manifest = read_submission_zip(path)
    except NotebookError as exc:
        raise UsageError(exc.message) from None
    folder = extraction_dir(work_dir, path, used)
    folder.mkdir(parents=True)
    (folder / EXTRACTED_FROM).write_text(str(path), encoding="utf-8")
    target = folder / (sanitize_student_id(PurePosixPath(name).stem) + ".ipynb")
    target.write_bytes(data)
    os.utime(target, (path.stat().st_mtime,) * 2)  # attempts are ordered by the zip's time, not the extraction's
    return target, manifest


def _manifest_student(manifest: dict[str, Any]) -> str | None:
    sid = manifest.get("student_id")
    return sanitize_student_id(sid) if isinstance(sid, str) and sid.strip() else None


def _submit_zip_unit(path: Path, work_dir: Path, used: set[str], source: str) -> _Unit:
    """A submit zip on its own (no LMS around it): the manifest's student id, else the zip's name."""
    by_name = sanitize_student_id(path.stem.removesuffix("-submission"))
    try:
        notebook, manifest = _extract_submit_zip(path, work_dir, used)
    except UsageError as exc:
        # A damaged or altered zip is this student's failed result, not the end of the batch.
        return _Unit(by_name, [path], source, meta={"lms": "plain", "submit_zip": path.name, "note": exc.message})
    student = _manifest_student(manifest) or by_name
    meta = {"lms": "plain", "submit_zip": path.name, "manifest_student_id": manifest.get("student_id")}
    return _Unit(student, [notebook], source, meta=meta)


def _open_submit_zips(unit: _Unit, work_dir: Path, used: set[str], fmt: str) -> None:
    """Replace the submit zips among an LMS submission's files by their notebooks; note a disagreeing id."""
    files = []
    for path in unit.files:
        if path.suffix.lower() != ".zip" or not _is_submit_zip(path):
            files.append(path)
            continue
        try:
            notebook, manifest = _extract_submit_zip(path, work_dir, used)
        except UsageError as exc:
            files.append(path)
            unit.meta.setdefault("notes", []).append(exc.message)
            continue
        files.append(notebook)
        said = _manifest_student(manifest)
        if said and said != unit.student:
            unit.meta.setdefault("notes", []).append(
                f"The submission zip {path.name} was made by `rlgrade submit --student {said}`, but the {fmt} "
                f"export gives it to student {unit.student}: it is graded as {unit.student}.")
    unit.files = files


def detect_format(rels: Iterable[PurePosixPath]) -> str:
    """The layout a list of relative file paths follows: ``gradescope``, ``moodle``, ``canvas`` or ``plain``.

    >>> detect_format([PurePosixPath("smithjane_LATE_42_7_hw1.ipynb")])
    'canvas'
    >>> detect_format([PurePosixPath("Jane Smith_17_assignsubmission_file_/hw1.ipynb")])
    'moodle'
    """
    files = [r for r in rels if not skipped(r)]
    if any(r.name == _METADATA for r in files):
        return "gradescope"
    # Judge by the notebooks when there are some: a stray README or the zip itself decides nothing.
    files = [r for r in files if r.suffix.lower() == ".ipynb"] or files
    if not files:
        return "plain"
    if all(_MOODLE_RE.match(r.parts[0]) for r in files):
        return "moodle"
    if all(_CANVAS_RE.match(r.name) for r in files):
        return "canvas"
    return "plain"


def _unwrap(root: Path, rels: list[PurePosixPath]) -> tuple[Path, list[PurePosixPath]]:
    """Step into folders that hold everything (`hw1/...`, an `assignment_7_export/`), unless a student's."""
    while rels and all(len(r.parts) > 1 for r in rels) and len({r.parts[0] for r in rels}) == 1:
        top = rels[0].parts[0]
        if _MOODLE_RE.match(top):
            break
        root = root / top
        rels = [PurePosixPath(*r.parts[1:]) for r in rels]
    return root, rels


# --------------------------------------------------------------------- layouts


def _canvas(root: Path, rels: list[PurePosixPath], source: str) -> list[_Unit]:
    units = []
    bad = []
    for rel in rels:
        m = _CANVAS_RE.match(rel.name)
        if not m:
            if rel.suffix.lower() == ".ipynb":
                bad.append(str(rel))
            continue  # a stray file that is not a submission
        meta: dict[str, Any] = {"name": m["name"], "late": bool(m["late"]), "canvas_user_id": m["user"],
                                "file_name": m["file"]}
        units.append(_Unit(sanitize_student_id(m["user"]), [root / rel], source,
                           submission_id=int(m["sub"]), meta=meta, per_file=True))
    _refuse_unmatched(bad, source, "canvas", "<name>_<user id>_<attachment id>_<file> (with LATE_ before the "
                                              "user id for late work)")
    if not units:
        raise UsageError(f"{source} is not a canvas export: no file is named <name>_<user id>_<attachment id>_<file>")
    return units


def _moodle(root: Path, rels: list[PurePosixPath], source: str) -> list[_Unit]:
    groups: dict[str, _Unit] = {}
    bad = []
    for rel in rels:
        m = _MOODLE_RE.match(rel.parts[0])
        if not m:
            if rel.suffix.lower() == ".ipynb":
                bad.append(str(rel))
            continue  # a stray file that is not a submission
        unit = groups.get(rel.parts[0])
        if unit is None:
            unit = groups[rel.parts[0]] = _Unit(sanitize_student_id(m["id"]), [], source,
                                                meta={"name": m["name"], "moodle_id": m["id"]})
        unit.files.append(root / rel)
    _refuse_unmatched(bad, source, "moodle", "<Full Name>_<id>_assignsubmission_file_/<file>")
    if not groups:
        raise UsageError(f"{source} is not a moodle export: no folder is named <Full Name>_<id>_assignsubmission_...")
    return list(groups.values())


def _gradescope(root: Path, rels: list[PurePosixPath], source: str) -> list[_Unit]:
    found = sorted((r for r in rels if r.name == _METADATA), key=lambda r: (len(r.parts), str(r)))
    if not found:
        raise UsageError(f"{source} is not a Gradescope export: it has no {_METADATA}")
    meta_rel = found[0]
    base = meta_rel.parent
    try:
        metadata = parse_yaml_subset((root / meta_rel).read_text(encoding="utf-8", errors="replace"))
    except ValueError as exc:
        raise UsageError(f"cannot read {source}/{meta_rel}: {exc}") from None
    if not isinstance(metadata, dict):
        raise UsageError(f"{source}/{meta_rel} does not map submission folders to their submitters")
    folders: dict[str, list[Path]] = {}
    for rel in rels:
        if rel == meta_rel or skipped(rel):
            continue
        try:
            inner = rel.relative_to(base)
        except ValueError:
            continue
        if len(inner.parts) < 2:
            continue  # loose files beside the metadata are not submissions
        folders.setdefault(inner.parts[0], []).append(root / rel)
    units = []
    for folder, files in sorted(folders.items()):
        entry = metadata.get(folder)
        entry = entry if isinstance(entry, dict) else {}
        submitters = [s for s in _get(entry, "submitters") or [] if isinstance(s, dict)]
        submitted_at = _iso_time(_get(entry, "created_at"))
        sub_id = _int(_get(entry, "id")) or _int(folder.rsplit("_", 1)[-1])
        if not submitters:
            units.append(_Unit(sanitize_student_id(folder), files, source, submitted_at, sub_id,
                               meta={"note": f"{folder} is not listed in {_METADATA}: the id is the folder name"}))
            continue
        ids = []
        for person in submitters:
            key = next((str(v).strip() for k in ("sid", "email", "name")
                        if (v := _get(person, k)) not in (None, "") and str(v).strip()), folder)
            ids.append(sanitize_student_id(key))
        for person, student in zip(submitters, ids, strict=True):
            meta: dict[str, Any] = {"gradescope_submission": folder}
            for k in ("name", "email", "sid"):
                v = _get(person, k)
                if v not in (None, ""):
                    meta[k] = str(v)
            if len(ids) > 1:
                meta["group"] = ids
            units.append(_Unit(student, list(files), source, submitted_at, sub_id, meta=meta))
    return units


_PARSERS = {"canvas": _canvas, "moodle": _moodle, "gradescope": _gradescope}


def _refuse_unmatched(bad: list[str], source: str, fmt: str, pattern: str) -> None:
    if bad:
        shown = ", ".join(bad[:3])
        raise UsageError(f"{source} is not a {fmt} export: {len(bad)} file(s) do not follow {pattern} "
                         f"(e.g. {shown}); pass --lms auto or the right format")


# --------------------------------------------------------------------- choosing and ordering


def _submissions(units: list[_Unit], notebook_name: str | None) -> list[Submission]:
    for unit in units:
        unit.chosen, unit.ignored = _pick(unit.files, notebook_name)
    by_student: dict[str, list[_Unit]] = {}
    for unit in units:
        by_student.setdefault(unit.student, []).append(unit)
    subs = []
    for _student, group in sorted(by_student.items()):
        kept, dropped = _prefer(group, notebook_name)
        kept.sort(key=_order_key(kept))
        ignored = sorted({str(p) for u in kept for p in u.ignored} | {str(u.chosen) for u in dropped})
        sha_cache = {u.chosen: file_sha256(u.chosen) for u in kept}
        # The same file twice (one export passed twice, say) is one attempt: the latest copy.
        latest = {sha_cache[u.chosen]: u for u in kept}
        kept = [u for u in kept if latest[sha_cache[u.chosen]] is u]
        for number, unit in enumerate(kept, start=1):
            meta = dict(unit.meta)
            meta.update(lms=_lms_of(unit), source=unit.source, attempt=number, attempts=len(kept),
                        superseded=number < len(kept))
            if unit.submission_id is not None:
                meta["submission_id"] = unit.submission_id
            if number == len(kept) and ignored:
                meta["ignored_files"] = ignored
            if unit.chosen.suffix.lower() != ".ipynb" and "submit_zip" not in meta:
                meta.setdefault("note", "this submission has no .ipynb notebook")
            subs.append(Submission(unit.chosen, unit.student, unit.submitted_at, sha_cache[unit.chosen], meta))
    return subs


def _pick(files: list[Path], notebook_name: str | None) -> tuple[Path, list[Path]]:
    """The file that is the submission, and the others: a notebook first, the expected one first among those."""
    files = sorted(files)
    notebooks = [f for f in files if _is_notebook(f)]
    if notebooks:
        named = [f for f in notebooks if notebook_name and _same_notebook(f, notebook_name)]
        chosen = (named or notebooks)[0]
    else:
        chosen = max(files, key=lambda f: (_mtime(f), str(f)))  # the newest of the other files
    return chosen, [f for f in files if f != chosen]


def _prefer(group: list[_Unit], notebook_name: str | None) -> tuple[list[_Unit], list[_Unit]]:
    """Which of one student's per-file submissions (Canvas) are real attempts, and which are extra files.

    A folder submission (Moodle, Gradescope) is an attempt whatever it holds. Among per-file ones,
    notebooks beat other files, and notebooks named like ``notebook_name`` beat other notebooks; a
    student who sent no notebook at all keeps their latest file, to be told it is not a notebook.
    """
    per_file = [u for u in group if u.per_file]
    if not per_file:
        return list(group), []
    notebooks = [u for u in per_file if _is_notebook(u.chosen)]
    if notebooks:
        named = [u for u in notebooks if notebook_name and _same_notebook(u.chosen, notebook_name)]
        chosen = named or notebooks
    else:
        chosen = [max(per_file, key=_order_key(per_file))]
    kept = [u for u in group if not u.per_file or u in chosen]
    return kept, [u for u in per_file if u not in chosen]


def _is_notebook(path: Path) -> bool:
    return path.suffix.lower() == ".ipynb"


def _same_notebook(path: Path, notebook_name: str) -> bool:
    want = Path(notebook_name).stem.casefold()
    m = _CANVAS_RE.match(path.name)
    stem = Path(m["file"] if m else path.name).stem
    return stem.casefold() == want or _CANVAS_COPY_RE.sub("", stem).casefold() == want


def _order_key(units: list[_Unit]) -> Any:
    """Order by submission time if every unit has one, else by LMS id if every unit has one, else by mtime."""
    if all(u.submitted_at for u in units):
        return lambda u: (dt.datetime.fromisoformat(u.submitted_at), u.submission_id or 0, _mtime(u.chosen),
                          str(u.chosen))
    if all(u.submission_id is not None for u in units):
        return lambda u: (u.submission_id, _mtime(u.chosen), str(u.chosen))
    return lambda u: (_mtime(u.chosen), str(u.chosen))


def _lms_of(unit: _Unit) -> str:
    if unit.meta.get("lms") == "plain":
        return "plain"
    if "canvas_user_id" in unit.meta:
        return "canvas"
    if "moodle_id" in unit.meta:
        return "moodle"
    return "gradescope"


def _plain(files: list[tuple[Path, str]]) -> list[Submission]:
    if not files:
        return []
    sources = {path: source for path, source in files}
    ids = unique_ids(sources)
    return [Submission(p, ids[p], None, file_sha256(p),
                       {"lms": "plain", "source": sources[p], "attempt": 1, "attempts": 1, "superseded": False})
            for p in ids]


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


def _get(mapping: dict[str, Any], key: str) -> Any:
    """Gradescope writes Ruby symbols as keys (``:sid``); accept plain keys too."""
    return mapping.get(f":{key}", mapping.get(key))


def _int(value: Any) -> int | None:
    try:
        return int(str(value).strip())
    except (TypeError, ValueError):
        return None


def _iso_time(value: Any) -> str | None:
    """A Ruby/YAML time such as ``2024-03-01 23:58:12.123456789 -0800`` as ISO 8601 in UTC, or None."""
    if isinstance(value, dict):  # !ruby/object:ActiveSupport::TimeWithZone {utc: ..., time: ...}
        value = value.get("utc") or value.get("time")
    if value is None:
        return None
    m = _TIME_RE.match(str(value).strip())
    if not m:
        return None
    frac = (m["frac"] or "")[:7]  # a dot and at most 6 digits
    tz = m["tz"] or "+00:00"
    if tz in ("Z", "UTC"):
        tz = "+00:00"
    elif ":" not in tz:
        tz = f"{tz[:3]}:{tz[3:]}"
    clock = m["time"] if m["time"].count(":") == 2 else m["time"] + ":00"
    try:
        moment = dt.datetime.fromisoformat(f"{m['date']}T{clock}{frac}{tz}")
    except ValueError:
        return None
    return moment.astimezone(dt.UTC).isoformat()



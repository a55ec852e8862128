"""Zips extracted safely: no path outside the destination, no links, bounded size and file count.

What a TA downloads from an LMS is data from many students: a member named ``../../x``, a symlink, a zip bomb
or a hundred thousand files is refused with a message before anything is written outside ``dest``.
"""

from __future__ import annotations

import datetime as dt
import os
import re
import shutil
import stat
import zipfile
from pathlib import Path, PurePosixPath

from grader.core.errors import UsageError
from grader.course.notebook import sanitize_student_id

__all__ = ["MAX_FILES", "MAX_TOTAL_BYTES", "extraction_dir", "safe_extract", "scan", "skipped"]

MAX_TOTAL_BYTES = 2 * 1024**3
MAX_FILES = 10_000
_CHUNK = 1024 * 1024
EXTRACTED_FROM = ".rlgrade-intake"
"""The file in each extraction folder naming the archive it came from (so a rerun knows its own folders)."""
_SKIP_FILES = frozenset({".DS_Store", "Thumbs.db", "desktop.ini"})
_SKIP_DIRS = frozenset({"__MACOSX", ".ipynb_checkpoints", "__pycache__"})

def safe_extract(archive: Path, dest: Path, *, max_total_bytes: int = MAX_TOTAL_BYTES,
                 max_files: int = MAX_FILES) -> list[PurePosixPath]:
    """Extract a zip into the new folder ``dest``, refusing anything that could escape it.

    Refused (``UsageError``, and nothing is left in ``dest``): member names
    that are absolute or climb out with ``..`` (also written with
    backslashes), symbolic links, password-protected members, one name twice,
    more than ``max_files`` files, or more than ``max_total_bytes`` bytes once
    expanded (counted while writing, not trusted from the zip's headers).
    ``__MACOSX/``, ``.ipynb_checkpoints/``, ``.DS_Store`` and ``._*`` files are
    skipped. Each file keeps the modification time the zip records.

    Returns:
        The extracted files, relative to ``dest``, sorted.
    """
    archive, dest = Path(archive), Path(dest)
    try:
        zf = zipfile.ZipFile(archive)
    except zipfile.BadZipFile as exc:
        raise UsageError(f"{archive} is not a readable zip archive ({exc}); download it again") from None
    except OSError as exc:
        raise UsageError(f"cannot read {archive}: {exc.strerror or exc}") from None
    with zf:
        members = _plan(zf, archive, max_total_bytes, max_files)
        if dest.exists():
            raise UsageError(f"cannot extract {archive}: {dest} already exists")
        dest.mkdir(parents=True)
        (dest / EXTRACTED_FROM).write_text(f"extracted by rlgrade from {archive}\n")
        try:
            written = 0
            for info, rel in members:
                written = _extract_member(zf, info, dest, rel, written, max_total_bytes, archive)
        except BaseException:
            shutil.rmtree(dest, ignore_errors=True)
            raise
    return sorted(rel for _, rel in members)


def _plan(zf: zipfile.ZipFile, archive: Path, max_total_bytes: int,
          max_files: int) -> list[tuple[zipfile.ZipInfo, PurePosixPath]]:
    members: list[tuple[zipfile.ZipInfo, PurePosixPath]] = []
    seen: set[PurePosixPath] = set()
    declared = 0
    for info in zf.infolist():
        name = info.filename
        rel = _member_path(name, archive)
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise UsageError(f"{archive} contains a symbolic link ({name!r}); links could point outside the "
                             "extraction folder, so this zip is refused. Re-create it without links.")
        if info.is_dir() or rel is None or skipped(rel):
            continue
        if info.flag_bits & 0x1:
            raise UsageError(f"{archive}: {name!r} is password-protected; export the submissions again without "
                             "a password")
        if rel in seen:
            raise UsageError(f"{archive} contains {rel} twice; it is damaged or was built to overwrite files")
        seen.add(rel)
        members.append((info, rel))
        declared += info.file_size
        if len(members) > max_files:
            raise UsageError(f"{archive} holds more than {max_files:,} files; if that is really a class export, "
                             "raise the limit (max_files)")
        if declared > max_total_bytes:
            raise UsageError(f"{archive} expands to more than {_mb(max_total_bytes)}, the limit (a zip bomb, or "
                             "an export with huge files: raise max_total_bytes if you trust it)")
    return members


def _member_path(name: str, archive: Path) -> PurePosixPath | None:
    if "\0" in name:
        raise UsageError(f"{archive} has a member name containing a NUL byte; the zip is refused")
    text = name.replace("\\", "/")
    if text.startswith("/") or re.match(r"^[A-Za-z]:", text):
        raise UsageError(f"{archive} contains an absolute path {name!r}; the zip is refused (it could write "
                         "anywhere on this computer)")
    parts = [p for p in text.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise UsageError(f"{archive} contains the path {name!r}, which climbs out of the extraction folder "
                         "with '..'; the zip is refused")
    return PurePosixPath(*parts) if parts else None


def _extract_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, dest: Path, rel: PurePosixPath, written: int,
                    max_total_bytes: int, archive: Path) -> int:
    target = dest.joinpath(*rel.parts)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        # O_EXCL | O_NOFOLLOW: never write through anything that was already there.
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except OSError as exc:
        raise UsageError(f"cannot extract {rel} from {archive}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as out, zf.open(info) as src:
            while chunk := src.read(_CHUNK):
                written += len(chunk)
                if written > max_total_bytes:
                    raise UsageError(f"{archive} expands to more than {_mb(max_total_bytes)}, the limit "
                                     "(a zip bomb, or raise max_total_bytes if you trust it)")
                out.write(chunk)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, RuntimeError, ValueError) as exc:
        raise UsageError(f"{archive}: {rel} cannot be extracted ({exc}); download the zip again") from None
    except OSError as exc:
        raise UsageError(f"cannot extract {rel} from {archive}: {exc.strerror or exc}") from None
    try:
        moment = dt.datetime(*info.date_time).timestamp()
        os.utime(target, (moment, moment))
    except (OverflowError, ValueError, OSError):
        pass  # a bad date in the zip only costs the fallback ordering
    return written


def extraction_dir(work_dir: Path, archive: Path, used: set[str]) -> Path:
    base = sanitize_student_id(archive.stem)
    name, number = base, 2
    while True:
        candidate = work_dir / name
        if name.casefold() not in used:
            if not candidate.exists() and not candidate.is_symlink():
                break
            # Only ever delete a folder this module made (it holds the marker file).
            if candidate.is_dir() and not candidate.is_symlink() and (candidate / EXTRACTED_FROM).is_file():
                shutil.rmtree(candidate)
                break
        name, number = f"{base}-{number}", number + 1
    used.add(name.casefold())
    return candidate


def scan(root: Path) -> list[PurePosixPath]:
    rels = []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        dirnames[:] = sorted(d for d in dirnames if d not in _SKIP_DIRS)
        base = Path(dirpath)
        for name in sorted(filenames):
            full = base / name
            if full.is_symlink() or not full.is_file():
                continue
            rel = PurePosixPath(*full.relative_to(root).parts)
            if not skipped(rel):
                rels.append(rel)
    return rels


def skipped(rel: PurePosixPath) -> bool:
    if any(part in _SKIP_DIRS for part in rel.parts):
        return True
    return rel.name in _SKIP_FILES or rel.name == EXTRACTED_FROM or rel.name.startswith("._")


def _mb(n: int) -> str:
    return f"{n / 2**20:,.0f} MB"

"""A wheel of the rlgrade that is running, for the student bundle (``rlgrade release``).

Students install rlgrade from their assignment's bundle, not from a package
index, so the bundle carries a wheel built at release time from the very
``grader`` package that will grade them: a course that updates its grader
later does not change what an old bundle installs.

The wheel is assembled directly from the installed package's files (an
editable install's source tree, or site-packages) with the metadata of the
project (``pyproject.toml`` beside the package when there is one, else the
installed distribution's), so no build tool or network is needed. It is
reproducible: the same files give the same bytes (fixed timestamps, sorted
entries).

Its version is the project's version with a local label holding a digest of
the files, e.g. ``0.1.0+r3f9c2a7b1d``. Package indexes refuse local labels, so
``rlgrade==0.1.0+r3f9c2a7b1d`` can only ever be satisfied by this wheel, never
by a package of the same name someone put on PyPI.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import io
import re
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

from grader.core.errors import ConfigError

__all__ = ["WheelInfo", "build_wheel", "package_digest"]

PACKAGE = "grader"
DIST_NAME = "rlgrade"
_EPOCH = (1980, 1, 1, 0, 0, 0)
_SKIP_PARTS = {"__pycache__"}
_SKIP_SUFFIXES = {".pyc", ".pyo"}


@dataclass(frozen=True)
class WheelInfo:
    """A wheel written by :func:`build_wheel`."""

    path: Path
    version: str
    """The wheel's version, with its local label (``0.1.0+r3f9c2a7b1d``)."""
    sha256: str
    requires: tuple[str, ...]
    """``Requires-Dist`` lines of the core (extras excluded)."""


@dataclass(frozen=True)
class _Metadata:
    version: str
    summary: str
    requires_python: str
    requires: tuple[str, ...]
    extras: dict[str, tuple[str, ...]]
    scripts: dict[str, str]


def _package_dir() -> Path:
    return Path(__file__).resolve().parents[1]


def _package_files() -> list[Path]:
    root = _package_dir()
    files = []
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if path.is_file() and not (_SKIP_PARTS & set(rel.parts)) and path.suffix not in _SKIP_SUFFIXES \
                and not any(p.startswith(".") for p in rel.parts):
            files.append(path)
    return files


def package_digest() -> str:
    """SHA-256 over the package's files (names and contents): what the wheel's local label is made of."""
    h = hashlib.sha256()
    root = _package_dir()
    for path in _package_files():
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def _from_pyproject(path: Path) -> _Metadata | None:
    try:
        project = tomllib.loads(path.read_text(encoding="utf-8")).get("project", {})
    except (OSError, tomllib.TOMLDecodeError):
        return None
    if project.get("name") != DIST_NAME:
        return None
    extras = {k: tuple(v) for k, v in (project.get("optional-dependencies") or {}).items()}
    return _Metadata(str(project.get("version", "0")), str(project.get("description", "")),
                     str(project.get("requires-python", "")), tuple(project.get("dependencies", [])), extras,
                     dict(project.get("scripts", {})))


def _from_installed() -> _Metadata:
    try:
        dist = importlib.metadata.distribution(DIST_NAME)
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError("rlgrade is not installed as a package (no metadata found): install it with "
                          "`pip install -e .` or from its wheel before releasing") from None
    meta = dist.metadata
    core: list[str] = []
    extras: dict[str, list[str]] = {}
    for req in dist.requires or []:
        m = re.search(r";\s*extra\s*==\s*['\"]([^'\"]+)['\"]\s*$", req)
        if m:
            extras.setdefault(m.group(1), []).append(req[:m.start()].strip())
        else:
            core.append(req)
    scripts = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
    version = str(meta["Version"]).split("+", 1)[0]
    return _Metadata(version, _header(meta, "Summary"), _header(meta, "Requires-Python"), tuple(core),
                     {k: tuple(v) for k, v in extras.items()}, scripts)


def _header(meta: importlib.metadata.PackageMetadata, name: str) -> str:
    """The metadata field ``name``, or "" when it is absent (``PackageMetadata`` declares no ``get`` before 3.12)."""
    return str(meta[name] or "") if name in meta else ""


def project_metadata() -> _Metadata:
    """The project's metadata: the source tree's ``pyproject.toml`` if the package sits in one, else the installed."""
    return _from_pyproject(_package_dir().parent / "pyproject.toml") or _from_installed()


def _metadata_text(meta: _Metadata, version: str) -> str:
    lines = ["Metadata-Version: 2.1", f"Name: {DIST_NAME}", f"Version: {version}"]
    if meta.summary:
        lines.append(f"Summary: {meta.summary}")
    if meta.requires_python:
        lines.append(f"Requires-Python: {meta.requires_python}")
    lines += [f"Requires-Dist: {req}" for req in meta.requires]
    for extra, reqs in sorted(meta.extras.items()):
        lines.append(f"Provides-Extra: {extra}")
        lines += [f"Requires-Dist: {req}; extra == \"{extra}\"" for req in reqs]
    return "\n".join(lines) + "\n"


def _record_line(name: str, data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{name},sha256={digest},{len(data)}"


def _add(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_EPOCH)
    info.external_attr = 0o644 << 16
    info.compress_type = zipfile.ZIP_DEFLATED
    zf.writestr(info, data)


def build_wheel(out_dir: Path) -> WheelInfo:
    """Write ``rlgrade-<version>-py3-none-any.whl`` of the running rlgrade into ``out_dir``.

    Returns:
        The wheel's path, version (with its local label), SHA-256 and core requirements.
    """
    meta = project_metadata()
    version = f"{meta.version}+r{package_digest()[:10]}"
    dist_info = f"{DIST_NAME}-{version}.dist-info"
    entries: list[tuple[str, bytes]] = []
    root = _package_dir()
    for path in _package_files():
        entries.append((f"{PACKAGE}/{path.relative_to(root).as_posix()}", path.read_bytes()))
    entries.append((f"{dist_info}/METADATA", _metadata_text(meta, version).encode()))
    entries.append((f"{dist_info}/WHEEL", b"Wheel-Version: 1.0\nGenerator: rlgrade release\n"
                                         b"Root-Is-Purelib: true\nTag: py3-none-any\n"))
    if meta.scripts:
        scripts = "".join(f"{name} = {target}\n" for name, target in sorted(meta.scripts.items()))
        entries.append((f"{dist_info}/entry_points.txt", f"[console_scripts]\n{scripts}".encode()))
    entries.append((f"{dist_info}/top_level.txt", f"{PACKAGE}\n".encode()))
    record = "\n".join([*(_record_line(n, d) for n, d in entries), f"{dist_info}/RECORD,,"]) + "\n"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries:
            _add(zf, name, data)
        _add(zf, f"{dist_info}/RECORD", record.encode())
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{DIST_NAME}-{version}-py3-none-any.whl"
    data = buf.getvalue()
    path.write_bytes(data)
    return WheelInfo(path, version, hashlib.sha256(data).hexdigest(), meta.requires)

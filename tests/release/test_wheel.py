"""The wheel of rlgrade that goes into every student bundle."""

from __future__ import annotations

import base64
import hashlib
import zipfile
from pathlib import Path

from grader.release.wheel import build_wheel, package_digest

REPO = Path(__file__).resolve().parents[2]


def test_the_wheel_holds_the_package_and_is_reproducible(tmp_path):
    first = build_wheel(tmp_path / "a")
    second = build_wheel(tmp_path / "b")
    assert first.path.read_bytes() == second.path.read_bytes()  # same files, same bytes
    assert first.path.name == f"rlgrade-{first.version}-py3-none-any.whl"
    assert first.version.endswith(f"+r{package_digest()[:10]}")  # a local label: no index can serve it
    with zipfile.ZipFile(first.path) as zf:
        names = set(zf.namelist())
        package = {p.relative_to(REPO).as_posix() for p in (REPO / "grader").rglob("*")
                   if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}
        assert {n for n in names if n.startswith("grader/")} == package
        assert "grader/portal/templates/base.html" in names or any(n.startswith("grader/portal/templates/")
                                                                   for n in names)
        dist = f"rlgrade-{first.version}.dist-info"
        # Every file is recorded with its hash, as pip checks.
        for line in zf.read(f"{dist}/RECORD").decode().splitlines():
            name, digest, size = line.split(",")
            if name.endswith("RECORD"):
                continue
            data = zf.read(name)
            assert digest == "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            assert int(size) == len(data)
        assert zf.read(f"{dist}/entry_points.txt").decode() == "[console_scripts]\nrlgrade = grader.cli:main\n"
        metadata = zf.read(f"{dist}/METADATA").decode()
    core = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:") and "extra ==" not in line]
    assert any("numpy" in line for line in core) and any("nbclient" in line for line in core)
    for heavy in ("torch", "flask", "waitress", "dask", "selenium", "pytest"):
        assert not any(heavy in line for line in core), f"{heavy} must not be a core dependency"
    assert 'Requires-Dist: torch==2.13.0; extra == "torch"' in metadata
    assert "Provides-Extra: portal" in metadata and "Provides-Extra: dask" in metadata

"""The zip ``rlgrade submit`` writes: the executed notebook and a manifest with its checksum."""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path
from typing import Any

from grader.core.errors import NotebookError

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = 1


def read_submission_zip(path: Path) -> tuple[str, bytes, dict[str, Any]]:
    """Open a zip ``rlgrade submit`` wrote: ``(notebook name, notebook bytes, manifest)``.

    Raises:
        NotebookError: If the zip is damaged, has no notebook or manifest, or
            the notebook's SHA-256 differs from the manifest's.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            manifest = json.loads(zf.read(MANIFEST_NAME))
            name = str(manifest["notebook"])
            data = zf.read(name)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise NotebookError(f"{Path(path).name} is not a submission written by `rlgrade submit` ({exc}); "
                            "run `rlgrade submit NOTEBOOK` and upload the zip it writes.") from None
    if hashlib.sha256(data).hexdigest() != manifest.get("sha256"):
        raise NotebookError(f"{Path(path).name}: the notebook inside does not match its manifest (the zip was "
                            "changed after `rlgrade submit` wrote it); submit again.")
    return name, data, manifest

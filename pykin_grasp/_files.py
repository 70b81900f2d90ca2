"""Writing a file so that readers see the old file or the whole new one, never a part."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

# A temporary not written to for this long belongs to no running save (a writer streams into it).
STALE_SECONDS = 30.0


def atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """Call ``write(temporary_path)``, then move that file onto ``path`` with one ``os.replace``
    (a hidden temporary file in the same folder; removed again if ``write`` raises). The file
    gets the permissions a plain ``open(path, "w")`` would give (mkstemp's are owner-only).

    Temporaries of the same target that a killed writer left behind (untouched for
    ``STALE_SECONDS``) are removed first, so an interrupted save costs no disk for long."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    try:
        write(temporary)
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


def _umask() -> int:
    mask = os.umask(0o022)  # reading the umask means setting it; put it straight back
    os.umask(mask)
    return mask


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Remove the hidden temporaries ``.NAME.*.tmp`` of ``path`` that no save has written to for
    ``STALE_SECONDS``; returns those removed."""
    import time

    removed = []
    now = time.time()
    for candidate in Path(path).parent.glob(f".{Path(path).name}.*.tmp"):
        try:
            if now - candidate.stat().st_mtime >= STALE_SECONDS:
                candidate.unlink()
                removed.append(candidate)
        except FileNotFoundError:  # another save finished with it meanwhile
            continue
    return removed

"""Keep numba's on-disk kernel cache consistent with the sources it was built from.

numba invalidates a cached function only when *its own* file changes, not
when a kernel it calls or inlines from another module does; after an edit
(or a ``git pull``) a stale kernel would silently keep running.  Each
package with compiled kernels calls :func:`drop_stale_cache` before it
imports them: when the package's sources differ from those the cache was
built from, the cache files are deleted and numba rebuilds them.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["drop_stale_cache"]


def drop_stale_cache(package_dir: str | Path) -> None:
    """Delete ``package_dir``'s numba cache files if its ``*.py`` sources changed."""
    package_dir = Path(package_dir)
    digest = hashlib.sha256()
    for src in sorted(package_dir.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    cache = package_dir / "__pycache__"
    stamp = cache / "numba-sources.sha256"
    try:
        if stamp.read_text() == digest.hexdigest():
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for stale in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            stale.unlink(missing_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:
        pass  # a read-only install: numba then caches nowhere and compiles afresh

"""Atomic text files for the layer's outputs (EDS) and the device's parameter file.

Written to a temporary file beside the target, flushed to disk, then renamed onto it: a reader
sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import os
import tempfile


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8",
                      errors: str = "strict", newline: str | None = None) -> None:
    """Write ``text`` to ``path`` atomically (temporary file + fsync + os.replace)."""
    directory = os.path.dirname(os.path.abspath(path))
    name = os.path.basename(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding=encoding, errors=errors, newline=newline) as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the file gets the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise

"""Silencing libraries that write to the process's standard error (CGAL's progress, ITK's
MetaIO and NIfTI complaints, meshio's warnings), so that a user sees taoreg's one line."""
import contextlib
import os
import sys
import tempfile


@contextlib.contextmanager
def captured_stderr():
    """Send file descriptor 2 (C and Python writes alike) to a temporary file, and restore it.

    Yields the file, so a caller can quote what the library said in its own message.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    log = tempfile.TemporaryFile()
    try:
        os.dup2(log.fileno(), 2)
        yield log
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        log.close()


def last_line(log):
    """The last non-empty line a captured library wrote ('' if none)."""
    log.flush()
    log.seek(0)
    lines = [l.strip() for l in log.read().decode("utf-8", "replace").splitlines() if l.strip()]
    return lines[-1] if lines else ""

"""The console of a run, kept for taoreg.log: every line taoreg prints (progress, warnings,
errors; stdout and stderr interleaved as printed) is also recorded in memory, on every rank
(rank 0's is what is written).  Only Python-level writes are seen: what PETSc or CGAL print
from C (-elast_ksp_monitor, ...) goes to the console only.

Control characters in what is printed (an ESC or a carriage return in a label name or a
path, which a terminal would obey) are shown escaped, on the console and in the log, as
taoreg.app.options.printable shows them; newlines and tabs are kept, for what is printed
on several lines (-help, a traceback).  A newline inside one message (a label name) cannot
be told apart here: the lines of the library's log are escaped whole (app.modes.progress)."""
import contextlib
import io
import sys
import threading


class _Tee:
    """A text stream that writes to the stream it replaces and to a shared buffer."""

    def __init__(self, stream, buffer, lock):
        self._stream, self._buffer, self._lock = stream, buffer, lock

    def write(self, text):
        if not isinstance(text, str):  # the real stream's error
            return self._stream.write(text)
        shown = escaped(text)
        with self._lock:
            self._buffer.write(shown)
        self._stream.write(shown)
        return len(text)

    def writelines(self, lines):
        for line in lines:
            self.write(line)

    def __getattr__(self, name):  # flush, fileno, isatty, encoding, ...: the real stream's
        return getattr(self._stream, name)


def escaped(text):
    """text with its control characters escaped (ESC -> \\x1b, CR -> \\r), newlines and tabs kept."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() or c in "\n\t" else c.encode("unicode_escape").decode("ascii")
                   for c in text)


class Recording:
    """What was printed since recording() began: text()."""

    def __init__(self):
        self._buffer, self._lock = io.StringIO(), threading.Lock()

    def text(self):
        with self._lock:
            return self._buffer.getvalue()


_active = []  # the recordings under way, innermost last


@contextlib.contextmanager
def recording():
    """Record sys.stdout and sys.stderr (still printed) until the block ends; yields the Recording."""
    rec = Recording()
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (s if s is None else _Tee(s, rec._buffer, rec._lock) for s in saved)
    _active.append(rec)
    try:
        yield rec
    finally:
        _active.remove(rec)
        sys.stdout, sys.stderr = saved


def recorded():
    """The text printed since the innermost recording began (None outside any)."""
    return _active[-1].text() if _active else None

"""A watched folder: what a test asserts is never read into, written, moved or deleted by a
run that was only given a folder beside it.

    with untouched(tmp_path / "outside", tmp_path):   # or watch = Watched(...); watch.check()
        run(... -taoreg_output tmp_path/out ...)

Watched(root, *parents) records every entry under `root` (type, size, mode, mtime, link
target, SHA-256 of file contents) and the names directly in each parent, except `ignore`
(the output folder itself, which the run may write).  check() raises AssertionError naming
what changed.
"""
import contextlib
import hashlib
import os


def _entry(path):
    st = os.lstat(path)
    kind = "link" if os.path.islink(path) else "dir" if os.path.isdir(path) else "file"
    item = {"kind": kind, "mode": st.st_mode, "size": st.st_size, "mtime": st.st_mtime_ns}
    if kind == "link":
        item["target"] = os.readlink(path)
    elif kind == "file":
        with open(path, "rb") as fh:
            item["sha256"] = hashlib.sha256(fh.read()).hexdigest()
    return item


def snapshot(root):
    """{relative path: entry} of root and everything under it (links not followed)."""
    out = {".": _entry(root)}
    for folder, dirs, files in os.walk(root, followlinks=False):
        for name in dirs + files:
            path = os.path.join(folder, name)
            out[os.path.relpath(path, root)] = _entry(path)
    return out


class Watched:
    """The state of root (recursively) and of the names in each parent (ignore: names left out)."""

    def __init__(self, root, *parents, ignore=()):
        self.root, self.parents, self.ignore = str(root), [str(p) for p in parents], set(ignore)
        self.before = self._state()

    def _state(self):
        names = {p: sorted(n for n in os.listdir(p) if n not in self.ignore) for p in self.parents}
        return snapshot(self.root), names

    def check(self):
        (tree, names), (tree0, names0) = self._state(), self.before
        changed = sorted(k for k in set(tree) | set(tree0) if tree.get(k) != tree0.get(k))
        assert not changed, f"the watched folder {self.root} changed: {changed[:10]}"
        for p in self.parents:
            assert names[p] == names0[p], f"{p} changed: {sorted(set(names[p]) ^ set(names0[p]))}"


@contextlib.contextmanager
def untouched(root, *parents, ignore=()):
    """Assert that nothing under root, and no name in the parents but `ignore`, changes in the block."""
    watch = Watched(root, *parents, ignore=ignore)
    yield watch
    watch.check()


def plant_outside(folder):
    """A watched folder with a few files and a sub-folder in it (e.g. a user's files beside
    the output folder): returns its path."""
    os.makedirs(os.path.join(folder, "sub"), exist_ok=True)
    for name, text in (("notes.txt", "a user's file\n"), ("id_rsa", "PRIVATE KEY\n"), ("sub/data.csv", "x,y,z\n")):
        with open(os.path.join(folder, name), "w") as fh:
            fh.write(text)
    return str(folder)

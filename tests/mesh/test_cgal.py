"""CGAL's task, what the mesher's child process runs (run in-process here)."""
import os
import tempfile

import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.mesh.cgal import run_cgal


def test_cgal_failures(monkeypatch, capfd):
    """CGAL's task turns CGAL's failures into one line, with what CGAL printed, and keeps it
    off the console (mesh_from_labels then names the image: test_labels)."""
    import meshio
    import pygalmesh

    before = set(os.listdir(tempfile.gettempdir()))
    codes = np.pad(np.ones((4, 4, 4), np.uint8), 1)

    def fails(*args, **kwargs):
        os.write(2, b"CGAL error: precondition violated\n")
        raise RuntimeError("")

    monkeypatch.setattr(pygalmesh, "generate_from_inr", fails)
    with pytest.raises(InputError, match="CGAL could not mesh it .CGAL error: precondition violated"):
        run_cgal(codes, (1.0, 1.0, 1.0), 1.0, 0.5, 25.0, 3.0, 30.0, 0)
    os.write(2, b"fd 2 is back\n")  # restored after the error
    assert capfd.readouterr().err == "fd 2 is back\n"
    monkeypatch.setattr(pygalmesh, "generate_from_inr",
                        lambda *a, **k: meshio.Mesh(np.zeros((3, 3)), [("triangle", np.array([[0, 1, 2]]))]))
    with pytest.raises(InputError, match="CGAL returned no tetrahedra"):
        run_cgal(codes, (1.0, 1.0, 1.0), 1.0, 0.5, 25.0, 3.0, 30.0, 0)
    assert not [f for f in os.listdir(tempfile.gettempdir()) if f.endswith(".inr") and f not in before]

"""Mesh files: the formats, the region ids, and a clear refusal of every unreadable file."""
import meshio
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.mesh.io import read_mesh
from tests.helpers.meshes import box_mesh

TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])


def write(tmp_path, name, points, cells, cell_data=None):
    path = str(tmp_path / name)
    meshio.write(path, meshio.Mesh(points, cells, cell_data=cell_data or {}))
    return path


@pytest.mark.parametrize("name, key", [("m.vtu", "region"), ("m.xdmf", "region"),
                                       ("m.msh", "gmsh:physical")])
def test_formats_round_trip(tmp_path, name, key):
    box = box_mesh((2, 2, 2), (2.0, 2.0, 2.0), regions=lambda c: 1 + (c[:, 0] > 1))
    cd = {key: [box.regions]}
    if key.startswith("gmsh"):
        cd["gmsh:geometrical"] = [box.regions]
    kw = dict(file_format="gmsh22", binary=False) if name.endswith(".msh") else {}
    path = str(tmp_path / name)
    meshio.write(path, meshio.Mesh(box.points, [("tetra", box.tets)], cell_data=cd), **kw)
    m = read_mesh(path)
    assert np.allclose(m.points, box.points)
    assert np.array_equal(m.tets, box.tets)
    assert np.array_equal(m.regions, box.regions)


def test_region_key_named_array(tmp_path):
    path = write(tmp_path, "m.vtu", TET, [("tetra", [[0, 1, 2, 3]])],
                 {"organ": [np.array([4])], "quality": [np.array([0.5])]})
    assert read_mesh(path, "organ").regions.tolist() == [4]
    with pytest.raises(InputError, match="region_key"):
        read_mesh(path)  # two arrays, none with a known name: ambiguous
    with pytest.raises(InputError, match="no cell-data array 'tissue'"):
        read_mesh(path, "tissue")


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_mesh(str(tmp_path / "nothing.msh"))
    bad = tmp_path / "bad.msh"
    bad.write_text("$MeshFormat\ngarbage\n")
    with pytest.raises(InputError, match="cannot read mesh file .*bad.msh"):
        read_mesh(str(bad))
    other = tmp_path / "mesh.stl2"
    other.write_text("x")
    with pytest.raises(InputError, match="unknown format"):
        read_mesh(str(other))


def test_no_tetrahedra(tmp_path):
    path = write(tmp_path, "tri.vtu", TET, [("triangle", [[0, 1, 2]])], {"region": [np.array([1])]})
    with pytest.raises(InputError, match="no tetrahedra"):
        read_mesh(path)

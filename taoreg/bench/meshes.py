"""The benchmarks' meshes: gmsh box meshes of a given number of tetrahedra, made once and
cached as .npz in out/bench/meshes (mm; rank 0)."""
import os

import numpy as np

CACHE = os.path.join("out", "bench", "meshes")


def box_mesh_cached(n_tets, log=print):
    """An unstructured gmsh mesh of a 100 mm cube with a 30 mm spherical inclusion of about
    n_tets tetrahedra, cached as .npz (meshing 1M tetrahedra takes half a minute)."""
    from ..mesh.tetmesh import make_mesh

    h = (4.47e6 / n_tets) ** (1.0 / 3.0)  # h = 1 mm gives 4.47M tetrahedra
    path = os.path.join(CACHE, f"box_{n_tets}.npz")
    if not os.path.exists(path):
        from ..mesh import cad

        log(f"meshing about {n_tets} tetrahedra (h = {h:.2f} mm) ...")
        m = cad.box_with_inclusion(100.0, 30.0, h)
        os.makedirs(CACHE, exist_ok=True)
        np.savez(path + ".tmp.npz", points=m.points, tets=m.tets, regions=m.regions)
        os.replace(path + ".tmp.npz", path)
    d = np.load(path)
    return make_mesh(d["points"], d["tets"], d["regions"], source=f"box {n_tets}")

"""taoreg: physically-based deformable registration of segmented medical images, with PETSc/TAO.

The method is the paper this code calls "the seed" throughout: Lee, Foskey, Niethammer and
Lin, *Physically-based deformable image registration with material property and boundary
condition estimation*, ISBI 2010.  The moving anatomy is meshed with tetrahedra that
conform to the organ surfaces; linear elasticity K(E) u = F is simulated with PETSc; each
organ's Young's modulus E and the forces F on the organ surfaces are estimated with TAO so
that the simulated organ surfaces land on the reference ones.  "Section 2.2" or "Eq. 5" in a
comment refers to the seed.

Conventions: mm, kPa, and so forces in mN; ITK's physical coordinates (LPS: x to the
patient's left, y posterior, z superior).  The nodal displacement u of a mesh runs from
the moving to the reference anatomy (x -> x + u(x)); an ITK displacement field D on the
reference grid runs the other way (y -> y + D(y)), as ITK resamples.  Functions are
collective over MPI ranks unless they say "rank 0": inputs (meshes, images) live on rank 0.

The Python API::

    import taoreg
    result = taoreg.register("moving_labels.nii.gz", "reference_labels.nii.gz",
                             fixed_labels=(5,), alternate_cycles=10)
    print(result.E)                  # {label: kPa}
    result.write("out/case1")        # displacement.nii.gz, warped images, result.h5, ...

PETSc reads its options (solvers, TAO) when it is first used; to give options, call
petsc4py.init(sys.argv) before anything else.  The command line is `python -m taoreg
-options_file run.opts` (taoreg.app).

Packages, each standing only on those before it: the shared modules (errors, labels, grid,
parallel, output, quiet, version), mesh (tetrahedral meshes, meshing of label images,
partition and distribution, point location), fem (elements, K(E), solver, the elastic
models and their interface), inverse (surfaces, distance maps, the data terms and load
models and their interfaces, parameters, the problem and its adjoint gradient, optimizer,
register_mesh), imaging (images, landmarks, displacement fields, reference surfaces,
metrics, report, RegistrationInputs and register_images), app (the command line), and on
top phantom, compare (with the baselines) and bench.
"""
import importlib
import os

from .version import __version__  # noqa: F401 (the public API)

# name -> module of the public API; imported on first use, so that `import taoreg` does not
# initialize PETSc before the command line has given it its options
_API = {
    "RegistrationSettings": "taoreg.inverse.settings",
    "OptimizerSettings": "taoreg.inverse.optimizer",
    "ModelSettings": "taoreg.fem.forward",
    "MeshingSettings": "taoreg.mesh.labels",
    "register_mesh": "taoreg.inverse.register",
    "register_images": "taoreg.imaging.pipeline",
    "RegistrationInputs": "taoreg.imaging.inputs",
    "Registration": "taoreg.inverse.result",
    "ImageRegistration": "taoreg.imaging.result",
    "RegistrationState": "taoreg.inverse.state",
    "ForwardModel": "taoreg.fem.forward",
    "simulate": "taoreg.fem.simulation",
    "Simulation": "taoreg.fem.simulation",
    "TetMesh": "taoreg.mesh.tetmesh",
    "make_mesh": "taoreg.mesh.tetmesh",
    "read_mesh": "taoreg.mesh.io",
    "mesh_from_labels": "taoreg.mesh.labels",
    "Surface": "taoreg.inverse.surfaces",
    "read_surface": "taoreg.inverse.surfaces",
    "surfaces_from_labels": "taoreg.imaging.refsurface",
    "TaoregError": "taoreg.errors",
    "InputError": "taoreg.errors",
    "SolverError": "taoreg.errors",
}

__all__ = ["register", *_API]

MESH_FILES = (".msh", ".vtu", ".vtk", ".xdmf", ".xmf", ".mesh", ".med")


def register(moving, reference, settings=None, **kwargs):
    """Register the moving anatomy to the reference one; returns the result (write() writes it).

    moving, reference: two label images (file names or SimpleITK images), or a tetrahedral
    mesh (TetMesh or mesh file) and {label: reference surface (Surface or file)} of its
    organs.  settings: RegistrationSettings; any of its fields (and of its model and
    optimizer, and for label images of MeshingSettings) can be given by name, e.g.
    fixed_labels=(5,), E0={None: 10.0, 2: 30.0}, alternate_cycles=10, size_mm=3.0.  For label
    images, the fields of RegistrationInputs can be given by name too (moving_image,
    landmarks, reference_landmarks, moving_mesh, region_key, reference_surfaces,
    reference_image and landmark_pairs for the image and pair terms, outside_mesh,
    default_value).  The
    other keywords are those of register_images or register_mesh (log, on_phase_end, resume,
    comm).
    Collective: the inputs are read on rank 0.
    """
    from .errors import InputError
    from .inverse.settings import RegistrationSettings, setting_names
    from .mesh.tetmesh import TetMesh
    from .parallel import on_root, world

    if settings is not None and not isinstance(settings, RegistrationSettings):
        raise InputError(f"`settings` must be a RegistrationSettings (got {type(settings).__name__}); its fields "
                         f"can be given by name instead", collective=True)
    # the settings are checked before any input is read
    names = setting_names()
    settings = (settings or RegistrationSettings()).replace(**{k: v for k, v in kwargs.items() if k in names})
    kwargs = {k: v for k, v in kwargs.items() if k not in names}
    comm = kwargs.get("comm") or world()
    # rank 0 holds the inputs (the other ranks may pass None): it chooses the route for all
    is_mesh = comm.bcast(isinstance(moving, TetMesh) or (isinstance(moving, (str, os.PathLike))
                                                         and os.fspath(moving).lower().endswith(MESH_FILES))
                         if comm.rank == 0 else None, root=0)
    if is_mesh:
        from .inverse.register import register_mesh
        from .inverse.surfaces import surface_input
        from .mesh.io import read_mesh

        key = {"region_key": kwargs.pop("region_key")} if "region_key" in kwargs else {}
        mesh = on_root(comm, lambda: moving if isinstance(moving, TetMesh) else read_mesh(os.fspath(moving), **key))
        surfaces = on_root(comm, lambda: {int(l): surface_input(s) for l, s in reference.items()})
        return register_mesh(mesh, surfaces, settings, **kwargs)
    from dataclasses import fields

    from .imaging.inputs import RegistrationInputs
    from .imaging.pipeline import register_images

    given = {f.name for f in fields(RegistrationInputs)}
    inputs = RegistrationInputs(moving, reference, **{k: v for k, v in kwargs.items() if k in given})
    return register_images(inputs, settings, **{k: v for k, v in kwargs.items() if k not in given})


def __getattr__(name):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'taoreg' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))

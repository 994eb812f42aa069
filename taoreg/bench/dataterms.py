"""Data-term benchmark: the cost of one objective+gradient evaluation with the image term (and
with landmark pairs) against the same evaluation with the surfaces alone, on a phantom case.

python -m taoreg.bench dataterms [-bench_dataterms_case DIR] [-bench_dataterms_metrics ssd,lncc]
    [-bench_dataterms_margins 10,0] [-bench_dataterms_mesh_size 4]
DIR: a phantom case folder (python -m taoreg.phantom); without it a case of the comparison's
size (seed 1, clean) is made in out/bench/dataterms_case.  Both problems are built from the
same mesh and evaluated at their initial point in alternation (so the machine's drifts fall
on both alike), each evaluation one forward and one adjoint solve with the factor of that
point's K, as in an optimization between changes of E.
"""
import os
import sys
import time

from .common import interleaved_medians, option, run_case, table


# The -bench_ options of this benchmark: name, default, help (python -m taoreg.bench -help lists them).
OPTIONS = (
    ("dataterms_case", "", "a phantom case folder (default: one made in out/bench/dataterms_case)"),
    ("dataterms_mesh_size", "4", "mesh size (mm)"),
    ("dataterms_metrics", "ssd,lncc", "image metrics timed"),
    ("dataterms_margins", "10,0", "image margins (mm; 0: every voxel in the mesh)"),
)


def case(folder, mesh_size, metrics, margins):
    import petsc4py

    petsc4py.init(sys.argv[:1])
    import numpy as np

    from ..imaging.inputs import RegistrationInputs
    from ..imaging.pipeline import read_inputs, split_changes
    from ..inverse.setup import build
    from ..inverse.settings import RegistrationSettings
    from ..mesh.labels import MeshingSettings
    from ..parallel import world

    comm = world()
    f = lambda name: os.path.join(folder, name)  # noqa: E731
    settings, meshing = split_changes(RegistrationSettings(), MeshingSettings(),
                                      dict(fixed_labels=(5,), force_labels=(3, 4), size_mm=float(mesh_size)))
    given = RegistrationInputs(f("moving_labels.nii.gz"), f("reference_labels.nii.gz"),
                               moving_image=f("moving_image.nii.gz"), reference_image=f("reference_image.nii.gz"),
                               landmark_pairs=(f("landmarks_moving.csv"), f("landmarks_reference.csv")))
    inp = read_inputs(given, settings, meshing)
    settings = settings.replace(tissue_label=inp.tissue, organs=tuple(inp.organs), contour_uncertainty=0.5)
    quiet = lambda *a: None  # noqa: E731
    variants = [("surfaces", None, None, settings)]
    for metric in metrics:
        for margin in map(float, margins):
            variants.append((f"+ image ({metric}, margin {margin:g} mm)", inp.images, None,
                             settings.replace(image_metric=metric, image_margin=margin)))
    variants.append(("+ landmark pairs", None, inp.landmark_pairs, settings))
    setups, build_s = [], []
    for _, images, pairs, s in variants:
        t = time.perf_counter()
        setups.append(build(comm, s, inp.mesh, inp.reference_surfaces, images, pairs, log=quiet))
        build_s.append(time.perf_counter() - t)
    gs = [s.x0.duplicate() for s in setups]
    evals = [lambda s=s, g=g: s.problem.objective_gradient(s.x0, g) for s, g in zip(setups, gs)]
    for e in evals:  # the factorization of K at x0, outside the timing
        e()
    times = interleaved_medians(evals, budget=40.0, least=5, most=15)
    rows = []
    for (name, *_), s, t, b in zip(variants, setups, times, build_s):
        voxels = next((term.N for term in s.misfit.terms if term.name == "image"), 0)
        rows.append(dict(name=name, seconds=t, ratio=t / times[0], voxels=int(voxels), build_s=b))
    return dict(rows=rows, n_tets=int(setups[0].model.lm.n_elements), mesh_size=float(mesh_size),
                phi=[float(np.round(s.problem.last[1], 6)) for s in setups])


def main(opts):
    folder = option(opts, OPTIONS, "dataterms_case")
    if not folder:
        folder = os.path.join("out", "bench", "dataterms_case")
        if not os.path.exists(os.path.join(folder, "truth.json")):
            from ..parallel import world
            from ..phantom.case import make_phantom

            print(f"dataterms: making the phantom case {folder} ...", file=sys.stderr, flush=True)
            make_phantom(world(), folder, seed=1, spacing=(1.0, 1.0, 2.0), h=3.0, n_landmarks=4,
                         log=lambda s: print(s, file=sys.stderr, flush=True))
    h = float(option(opts, OPTIONS, "dataterms_mesh_size"))
    metrics = option(opts, OPTIONS, "dataterms_metrics").split(",")
    margins = option(opts, OPTIONS, "dataterms_margins").split(",")
    print(f"dataterms: {folder}, mesh size {h:g} mm ...", file=sys.stderr, flush=True)
    res = run_case("taoreg.bench.dataterms", ["case", folder, h, ",".join(metrics), ",".join(margins)])
    rows = [[r["name"], f"{r['voxels']:,}" if r["voxels"] else "-", f"{r['seconds']:.3f}", f"{r['ratio']:.2f}",
             f"{r['build_s']:.1f}"] for r in res["rows"]]
    return "\n".join([f"### One objective+gradient evaluation with the data terms ({res['n_tets']:,} tets, mesh size "
                      f"{res['mesh_size']:g} mm, 1 rank; {folder})", "",
                      table(["objective", "image voxels", "evaluation (s, median)", "against the surfaces alone",
                             "setup (s)"], rows)])


if __name__ == "__main__":
    import json

    if sys.argv[1] == "case":
        print(json.dumps(case(sys.argv[2], float(sys.argv[3]), sys.argv[4].split(","), sys.argv[5].split(","))))

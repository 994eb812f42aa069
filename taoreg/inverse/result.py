"""The result of a registration, and the files it is written to.

Units: mm, kPa, mN.  The displacement u is given at the nodes of the moving mesh and runs
from the moving to the reference anatomy: the node x moves to x + u(x).
"""
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .. import output
from ..errors import plain
from ..parallel import on_root, stage_end


@dataclass
class Registration:
    """A finished registration of a tetrahedral mesh to reference organ surfaces.

    The mesh and the arrays over it (displacement and forces (n, 3) per node, E_cells per
    tetrahedron) are on rank 0, None on the other ranks; the rest is on every rank.

    E: {label: Young's modulus in kPa} of every region; estimated: the labels whose E was
    estimated, E_sd their standard deviations (kPa, a lower bound: see
    inverse.summary.E_uncertainty; NaN for one a refit held at E0; whether the data
    determine each: summary["determined"]); label_names: {label: name} (messages, reports, the
    XDMF's region names); log_lines: the lines the run logged (the library's taoreg.log);
    history: one record per optimizer iteration (phase, cycle, iteration,
    objective in mm^2, RMS surface distances, E, ...); summary: everything above that is
    not an array, with the objective, the surface distances before and after, the solver's
    counts and times (what summary.json holds); stop_reason: why the optimization stopped,
    its parameter names marked as in taoreg.errors.
    """

    mesh: object
    E: dict
    estimated: tuple
    displacement: np.ndarray
    forces: np.ndarray
    E_cells: np.ndarray
    history: list
    summary: dict
    stop_reason: str
    comm: object = field(repr=False, default=None)
    started: float = field(repr=False, default_factory=time.perf_counter)
    E_sd: dict = None
    label_names: dict = None
    log_lines: list = field(repr=False, default=None)

    @property
    def converged(self):
        return self.summary["converged"]

    @property
    def physically_valid(self):
        """False when the FE map inverts elements (det(I + grad u) <= 0 somewhere)."""
        return self.summary["physically_valid"]

    @property
    def solver_failure(self):
        """True when a diverged solve ended the optimization (the best parameters are kept)."""
        return self.summary["solver_failure"]

    def write(self, folder, render=plain, console=None, vtu=False, provenance=None):
        """Write result.h5, result.xdmf (ParaView), taoreg.log and summary.json into folder
        (created if missing), all under temporary names and renamed together at the end;
        returns the names written.  console: a callable giving the run's console so far,
        written as taoreg.log (the command line passes it; default: the run's log_lines);
        vtu: also result.vtu; provenance: taoreg.output.Provenance, what the run records of
        itself (the command line's; default: the version, written by the Python API).

        Collective: rank 0 writes; an error there (a full disk, a folder that cannot be
        made) is raised on every rank.  render(text): how the parameter names in the stop
        reason are shown (the command line shows its option names)."""
        return on_root(self.comm, self._write, folder, render, console, vtu, provenance)

    def _write(self, folder, render, console, vtu, provenance):
        t = time.perf_counter()
        with output.Staging(folder) as st:
            self.write_into(st, render)
            if vtu:
                self.write_vtu(st.path("result.vtu"))
            self.write_summary(st, render, t, console, provenance)
            written = sorted(os.listdir(st.tmp))
        return written

    def write_into(self, staging, render=plain):
        """result.h5 and result.xdmf into a staging folder (rank 0)."""
        labels = np.array(sorted(self.E), dtype=self.mesh.regions.dtype)
        output.write_result(
            staging.path("result.h5"), staging.path("result.xdmf"), self.mesh.points, self.mesh.tets,
            point_data={"displacement": self.displacement, "force": self.forces},
            cell_data={"region": self.mesh.regions, "E": self.E_cells},
            groups={"parameters": {"labels": labels, "E": np.array([self.E[l] for l in labels]),
                                   "estimated": np.asarray(self.estimated)},
                    "history": history_arrays(self.history)},
            attrs={"objective": self.summary["objective"], "stop_reason": render(self.stop_reason)},
            region_names=self.label_names)

    def write_vtu(self, path):
        """The mesh and its fields as one VTK unstructured grid (meshio), for the tools that
        read VTU rather than XDMF: displacement, force (point data), region, E (cell data)."""
        import meshio

        mesh = self.mesh
        meshio.Mesh(mesh.points, [("tetra", mesh.tets)],
                    point_data={"displacement": self.displacement, "force": self.forces},
                    cell_data={"region": [mesh.regions], "E": [self.E_cells]}).write(path, binary=True)

    def write_summary(self, staging, render, started_output, console=None, provenance=None):
        """The provenance's files, taoreg.log (console(), by default the log_lines) and
        summary.json, last, with the time of the output and of the whole run (rank 0)."""
        s = self.summary
        provenance = provenance or output.library_provenance()
        provenance.write_into(staging, s, console or self.logged)
        s["stop_reason"] = render(self.stop_reason)
        stage_end(s["timing"], "output", started_output)
        s["time_s"] = time.perf_counter() - self.started
        s["files"] = provenance.manifest(staging)  # the set this summary belongs to, by SHA-256
        output.write_json(staging.path("summary.json"), s)

    def logged(self):
        """The lines the run logged, as a console's text ("" when none were kept)."""
        return "".join(line + "\n" for line in self.log_lines or ())


def history_arrays(history):
    """The optimizer's history as columns (for result.h5)."""
    if not history:
        return {}
    h = history
    out = {k: np.array([e[k] for e in h]) for k in ("cycle", "iteration", "objective", "rms_mm",
                                                     "gradient_norm", "forward_solves",
                                                     "adjoint_solves", "time_s")}
    out["round"] = np.array([e.get("round", 0) for e in h])  # a Galerkin round's evaluations (0: the full model's)
    out["phase"] = np.array([e["phase"] for e in h], dtype="S5")
    labels = sorted(h[0]["E"])
    out["E_labels"] = np.array(labels)
    out["E"] = np.array([[e["E"][l] for l in labels] for e in h])
    organs = sorted(h[0]["rms_by_organ"])
    out["organ_labels"] = np.array(organs)
    out["rms_by_organ_mm"] = np.array([[e["rms_by_organ"][l] for l in organs] for e in h])
    return out

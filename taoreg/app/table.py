"""taoreg's options: every -taoreg_ option, its type, help and section.

An option that sets a field of a settings dataclass takes its default from that field
(sets=...), so these defaults are the library's.  The others are the command line's own:
its inputs, its outputs and its console.
"""
from ..fem.forward import MATERIALS, PARTITIONS, ModelSettings
from ..imaging.inputs import CSV_SYSTEMS, OUTSIDE_MESH, RegistrationInputs
from ..imaging.result import ImageRegistration
from ..inverse.determined import UNDETERMINED
from ..inverse.image import IMAGE_METRICS
from ..inverse.loads import LOADS
from ..inverse.optimizer import OptimizerSettings
from ..inverse.settings import GRADIENTS, INITS, WEIGHTS, RegistrationSettings
from ..mesh.io import read_mesh
from ..mesh.labels import MeshingSettings
from .options import Table

PREFIX = "taoreg_"
MODES = ("register", "forward")


def taoreg_options():
    """The table of -taoreg_ options, in the order -help lists them."""
    t = Table(intro=[
        "taoreg options (tuning of the PETSc objects follows, under their own prefixes:",
        "  -elast_ksp_*/-elast_pc_* for the elasticity solver, -prescribed_* for systems with",
        "  prescribed displacements, -tao_* for the optimizer, -part_* for the partitioner):"])
    M, O, R, G = ModelSettings, OptimizerSettings, RegistrationSettings, MeshingSettings

    g = "general"
    t.add(g, "mode", "choice", "what to run: a registration, or one forward simulation", MODES[0], MODES)
    t.add(g, "output", "path", "output folder (created if missing)", "out")
    t.add(g, "label_names", "namemap", "names of labels in messages and reports, e.g. 1:prostate,2:bladder",
          sets=(R, "label_names"))
    t.add(g, "debug", "bool", "show the traceback of an error", False)
    t.add(g, "quiet", "bool", "print no progress lines", False)

    m = "mesh"
    t.add(m, "moving_mesh", "path", "tetrahedral mesh of the moving anatomy (.msh, .vtu, .xdmf; mm)")
    t.add(m, "region_key", "string", "cell-data array with the region id of each tetrahedron "
          "(auto: gmsh:physical, region, ...)", sets=(read_mesh, "region_key"))
    t.add(m, "partition", "choice", "how nodes are split over ranks: PETSc MatPartitioning "
          "(-part_mat_partitioning_type) or recursive coordinate bisection", choices=PARTITIONS,
          sets=(M, "partition"))
    t.add(m, "factor_memory_share", "real", "K is solved by a Cholesky factorization when the factor's "
          "predicted memory fits this share of the machine's RAM, by CG + GAMG beyond "
          "(-elast_ksp_type/-elast_pc_type override both)", sets=(M, "factor_memory_share"))
    t.add(m, "direct_max_tets", "int", "instead of the memory rule: meshes up to this size are factored, "
          "larger ones solved by CG + GAMG", default_text="by the memory rule", sets=(M, "direct_max_tets"))

    p = "physics"
    t.add(p, "E0", "labelmap", "Young's modulus in kPa per region: a default and/or LABEL:VALUE pairs, "
          "e.g. 10,3:30", sets=(M, "E0"))
    t.add(p, "poisson", "labelmap", "Poisson ratio per region, same syntax as -taoreg_E0", sets=(M, "poisson"))
    t.add(p, "material", "choice", "linear elasticity, or a compressible neo-Hookean material (finite "
          "strain; Newton by PETSc SNES, its options under -hyper_)", choices=MATERIALS, sets=(M, "material"))
    t.add(p, "fixed_labels", "labels", "regions whose nodes do not move (bone), e.g. 5,6", sets=(M, "fixed_labels"))
    t.add(p, "fix_outer_boundary", "bool", "also fix the nodes of the outer boundary of the mesh",
          sets=(M, "fix_outer_boundary"))

    i = "images"
    t.add(i, "moving_labels", "path", "label image of the moving anatomy (NIfTI, MetaImage, NRRD)")
    t.add(i, "reference_labels", "path", "label image of the reference anatomy")
    t.add(i, "moving_image", "path", "intensity image of the moving anatomy, to warp (optional)")
    t.add(i, "landmarks", "path", "points in the moving image (mm) to carry over: .csv (header x,y,z), "
          "Slicer .fcsv or .mrk.json, elastix .txt/.pts")
    t.add(i, "csv_coordinates", "choice", "coordinates of the CSV landmark files read (-taoreg_landmarks, "
          "-taoreg_reference_landmarks, -taoreg_landmark_pairs) and of landmarks.csv: LPS (ITK's, as every other "
          "file) or RAS (x and y negated; Slicer's .fcsv and .mrk.json say their own)", choices=CSV_SYSTEMS,
          sets=(RegistrationInputs, "csv_coordinates"))
    t.add(i, "reference_landmarks", "path", "the same landmarks in the reference image, in the same order, "
          "to measure the registration's error at them (not used by the fit)")
    t.add(i, "reference_image", "path", "intensity image of the reference anatomy: with -taoreg_moving_image, "
          "an image term in the objective (its options: -taoreg_image_*)")
    t.add(i, "landmark_pairs", "string", "MOVING,REFERENCE: two landmark files (.csv, .fcsv, .mrk.json, elastix) "
          "of the same points in both images, paired in order: a term |x + u(x) - y|^2 per pair in the objective")
    t.add(i, "image_weight", "real", "weight of the image term (mm^2: its value when the mean squared difference "
          "is twice the moving image's variance, or when no voxel correlates)", sets=(R, "image_weight"))
    t.add(i, "image_metric", "choice", "image term: sum of squared differences, or local normalized "
          "cross-correlation", choices=IMAGE_METRICS, sets=(R, "image_metric"))
    t.add(i, "image_exclude", "labels", "regions whose voxels the image term leaves out (none: every region "
          "but the fixed ones)", default_text="the organs (their interior flat, as the seed made it)",
          sets=(R, "image_exclude"))
    t.add(i, "image_margin", "real", "the image term takes the voxels within this distance (mm) of an organ's "
          "surface (0: every voxel in the mesh)", sets=(R, "image_margin"))
    t.add(i, "image_smoothing", "real", "Gaussian sigma (mm) applied to both intensity images before the image "
          "term compares them (0: none)", sets=(R, "image_smoothing"))
    t.add(i, "image_window", "real", "lncc: Gaussian sigma (mm) of the local windows", sets=(R, "image_window"))
    t.add(i, "pair_weight", "real", "weight of each landmark pair (as many surface nodes at the same distance)",
          sets=(R, "pair_weight"))
    t.add(i, "organs", "labels", "labels matched and estimated (with a mesh: which of the reference surfaces)",
          default_text="all labels except tissue and fixed (with a mesh: every reference surface)",
          sets=(R, "organs"))
    t.add(i, "margin", "real", "margin of tissue meshed around the organs (mm)", default_text="the whole image",
          sets=(G, "margin_mm"))
    t.add(i, "mesh_size", "real", "largest tetrahedron (circumradius, mm) of the mesh made from the labels",
          sets=(G, "size_mm"))
    t.add(i, "mesh_size_tissue", "real", "largest tetrahedron (circumradius, mm) of the tissue between and "
          "around the organs and of the fixed regions, remeshed by gmsh so that the tetrahedra grow to it "
          "with the distance from the organs (the mesh size: CGAL's uniform mesh)",
          default_text="3 x the mesh size (a graded mesh)",
          sets=(G, "tissue_size_mm"))
    t.add(i, "mesh_grading_band", "real", "graded mesh: distance (mm) from the organ surfaces within which "
          "the tissue keeps the organs' element size", sets=(G, "grading_band_mm"))
    t.add(i, "mesh_grading_rate", "real", "graded mesh: growth of the tissue's element edge (mm) per mm of "
          "distance beyond the band", sets=(G, "grading_rate"))
    t.add(i, "mesh_max_tets", "int", "most tetrahedra of the mesh made from the labels: a larger one is made "
          "again with all sizes grown (0: no bound)", sets=(G, "max_tets"))
    t.add(i, "mesh_facet_distance", "real", "largest distance of a mesh face from the label surface "
          "(mm; 0: half the smallest voxel spacing)", default_text="half the smallest voxel spacing",
          sets=(G, "facet_distance_mm"))
    t.add(i, "mesh_exude_bound", "real", "smallest dihedral angle (degrees) CGAL's sliver exuder "
          "aims at (0: improve for as long as it can, slower)", sets=(G, "exude_bound"))
    t.add(i, "report", "bool", "write report.png (slices before and after, convergence)",
          sets=(ImageRegistration.write, "report"))
    t.add(i, "vtu", "bool", "also write result.vtu: the mesh and its fields in one VTK file",
          sets=(ImageRegistration.write, "vtu"))
    t.add(i, "outside_mesh", "choice", "the displacement fields beyond the mesh: the nearest simulated "
          "voxel's displacement (continuous), or zero", OUTSIDE_MESH[0], OUTSIDE_MESH)

    r = "registration"
    t.add(r, "reference_surfaces", "namemap", "closed reference surface of each organ, LABEL:FILE pairs, "
          "e.g. 2:prostate.stl,3:bladder.stl", {})
    t.add(r, "tissue_label", "int", "region whose E stays at E0 and so fixes the scale of E and F",
          default_text="the largest label other than 0 that is neither an organ nor fixed (label 0 when no "
          "other is left, as in a 0/1 mask)", sets=(R, "tissue_label"))
    t.add(r, "estimate_labels", "labels", "regions whose E is estimated", default_text="all organs",
          sets=(R, "estimate_labels"))
    t.add(r, "estimate_poisson", "labels", "regions whose Poisson ratio is estimated too (any free region, "
          "the tissue's included)", default_text="none", sets=(R, "estimate_poisson"))
    t.add(r, "poisson_min", "real", "lower bound of an estimated Poisson ratio", sets=(R, "poisson_min"))
    t.add(r, "poisson_max", "real", "upper bound of an estimated Poisson ratio (< 0.5)", sets=(R, "poisson_max"))
    t.add(r, "force_labels", "labels", "organs that carry estimated loads (the others are passive)",
          default_text="all organs", sets=(R, "force_labels"))
    t.add(r, "loads", "choice", "load model: nodal forces at every surface node of the loaded organs (the seed), "
          "a pressure on each loaded organ's wall (a few parameters per organ), or a smooth traction field on the "
          "walls", choices=LOADS, sets=(R, "loads"))
    t.add(r, "pressure_modes", "int", "pressure loads: how many of each wall's smoothest pressure distributions "
          "are estimated (1: a uniform pressure per organ; more: its variation over the wall)",
          sets=(R, "pressure_modes"))
    t.add(r, "load_selection", "bool", "pressure loads: choose from the data which walls carry loads and in how "
          "many modes (1, 4 or pressure_modes; the least BIC of the surface residuals at the initial guess); "
          "0: every wall of force_labels in pressure_modes modes (off with force_penalty or energy_penalty)",
          sets=(R, "load_selection"))
    t.add(r, "boundary_modes", "int", "pressure loads: also a traction on the mesh's free outer boundary in "
          "this many of its smoothest distributions, 3 components each (0: none; motion driven from outside)",
          sets=(R, "boundary_modes"))
    t.add(r, "traction_smoothing", "real", "traction loads: gamma of the smoothness prior gamma/2 int |grad t|^2 "
          "over the walls (mm^2/kPa^2)", sets=(R, "traction_smoothing"))
    t.add(r, "E_min", "labelmap", "lower bound of E in kPa per region (> 0)", sets=(R, "E_min"))
    t.add(r, "E_max", "labelmap", "upper bound of E in kPa per region", sets=(R, "E_max"))
    t.add(r, "weights", "choice", "weight of a surface node: 1 (the seed) or its share of the "
          "organ's surface area", choices=WEIGHTS, sets=(R, "weights"))
    t.add(r, "distance_spacing", "real", "grid spacing of the distance maps (mm)", sets=(R, "distance_spacing"))
    t.add(r, "distance_margin", "real", "margin of the distance-map grids around each reference surface (mm)",
          sets=(R, "distance_margin"))
    t.add(r, "init", "choice", "initial forces: reactions to the closest-point displacements "
          "(seed section 2.2), or zero", choices=INITS, sets=(R, "init"))
    t.add(r, "gradient", "choice", "gradient by one adjoint solve, or by one solve per "
          "parameter (the seed's Eq. 7-8, slow; for checks)", choices=GRADIENTS, sets=(R, "gradient"))
    t.add(r, "alternate", "bool", "alternate load and elasticity phases (seed section 2.2); "
          "0 optimizes all parameters jointly", default_text="1 with nodal loads, 0 with pressures",
          sets=(O, "alternate"))
    t.add(r, "alternate_its", "int", "TAO iterations per phase of the alternating scheme", sets=(O, "alternate_its"))
    t.add(r, "alternate_cycles", "int", "maximum number of force+elasticity cycles", sets=(O, "alternate_cycles"))
    t.add(r, "alternate_rtol", "real", "stop when a cycle improves the objective by less than this (relative)",
          sets=(O, "alternate_rtol"))
    t.add(r, "rms_tol", "real", "stop when the RMS surface distance falls below this (mm)", sets=(O, "rms_tol"))
    t.add(r, "contour_uncertainty", "real", "how well the organ contours are known (mm): the fit stops "
          "once the RMS surface distance is that small (the discrepancy principle; 0: fit to rms_tol), and the "
          "uncertainty of E is scaled by it at least", default_text="half the smallest voxel spacing of the "
          "reference labels; 0 with reference surfaces", sets=(R, "contour_uncertainty"))
    t.add(r, "force_penalty", "real", "alpha of the force penalty alpha/2 sum |F_v|^2 (mm^2/mN^2; 0: none)",
          sets=(R, "force_penalty"))
    t.add(r, "energy_penalty", "real", "beta of the elastic-energy penalty beta/2 F.u (mm^2 per mN mm; "
          "0: none): prefers the least-energy deformation that explains the shapes", sets=(R, "energy_penalty"))
    t.add(r, "init_smoothing", "int", "smoothing iterations of the closest-point displacements of the "
          "initial guess along the surfaces (0: none)", sets=(R, "init_smoothing"))
    t.add(r, "restart", "path", "resume from this checkpoint.h5 (written after every phase in the "
          "output folder) with the same inputs and options")
    t.add(r, "restart_changes", "bool", "resume even when the checkpoint's run had other settings or other input files "
          "(they are listed; 0: refuse)", False)
    t.add(r, "E_gauss_newton", "bool", "start each E phase's BLMVM from the Gauss-Newton Hessian "
          "of Phi in E (one sensitivity solve per estimated E; 0: BLMVM's own scaling)", sets=(O, "E_gauss_newton"))
    t.add(r, "lag_pc", "bool", "through an E phase, precondition CG with the factor of an earlier E "
          "(0: refactor at every new E)", sets=(O, "lag_pc"))
    t.add(r, "lag_max_its", "int", "refactor when the lagged factor would need more CG iterations than "
          "this (bounded from the E ratios)", sets=(O, "lag_max_its"))
    t.add(r, "step_bound", "real", "a Gauss-Newton start's step changes no scaled parameter by more than this "
          "(Levenberg-Marquardt damping; 0: no bound)", default_text="0.25 with the neo-Hookean material, "
          "none with the linear one", sets=(O, "step_bound"))
    t.add(r, "force_scale", "real", "unit of the load parameters in the optimization variables, mN for "
          "nodal forces, kPa for pressures (0: the RMS of the initial guess's)", sets=(R, "force_scale"))
    t.add(r, "undetermined", "choice", "an E (or Poisson ratio) the data do not determine (at a bound, or its "
          "sd at least its value): report it as such, or refit: hold it at its E0 (the tissue's by default) and "
          "restart the fit over the rest (at most twice)", choices=UNDETERMINED, sets=(R, "undetermined"))

    f = "forward"
    t.add(f, "pressure", "labelmap", "forward: pressure in kPa on the boundary of a region, pushing it outwards "
          "(inflating it), e.g. 2:1.5", {})
    t.add(f, "nodal_forces", "path", "forward: CSV with header node,fx,fy,fz (node index in the mesh file, "
          "force in mN)")
    return t


OPTIONS = taoreg_options()

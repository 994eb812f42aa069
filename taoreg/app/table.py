"""taoreg's options: every -taoreg_ option, its type, help and section.

An option that sets a field of a settings dataclass takes its default from that field
(sets=...), so these defaults are the library's.  The others are the command line's own:
its inputs, its outputs and its console.
"""
from ..fem.forward import MATERIALS, PARTITIONS, ModelSettings
from ..imaging.inputs import CSV_SYSTEMS, INTERPOLATORS, OUTSIDE_MESH, RegistrationInputs
from ..imaging.result import IMAGE_FORMATS, ImageRegistration
from ..inverse.determined import UNDETERMINED
from ..inverse.image import IMAGE_METRICS
from ..inverse.loads import LOADS
from ..inverse.optimizer import OptimizerSettings
from ..inverse.settings import GRADIENTS, INITS, WEIGHTS, RegistrationSettings
from ..mesh.io import read_mesh
from ..mesh.labels import MeshingSettings
from .options import Table

PREFIX = "taoreg_"
MODES = ("register", "forward", "apply")


def taoreg_options():
    """The table of -taoreg_ options, in the order -help lists them."""
    t = Table(intro=["taoreg's options, by job (python -m taoreg -help petsc lists PETSc's):"])
    M, O, R, G = ModelSettings, OptimizerSettings, RegistrationSettings, MeshingSettings

    s = "general"  # what to run, where the results go
    t.add(s, "mode", "choice", "what to run: a registration, one forward simulation, or a registration's "
          "result applied to other data (the [apply] options)", MODES[0], MODES)
    t.add(s, "output", "path", "output folder (created if missing)", "out")
    t.add(s, "label_names", "namemap", "names of labels in messages and reports, e.g. 1:prostate,2:bladder",
          sets=(R, "label_names"))
    t.add(s, "debug", "bool", "show the traceback of an error", False)
    t.add(s, "quiet", "bool", "print no progress lines", False)

    s = "inputs"  # what is registered
    t.add(s, "moving_labels", "path", "label image of the moving anatomy (NIfTI, MetaImage, NRRD, a DICOM "
          "series folder)")
    t.add(s, "reference_labels", "path", "label image of the reference anatomy")
    t.add(s, "moving_mesh", "path", "tetrahedral mesh of the moving anatomy (.msh, .vtu, .xdmf; mm)")
    t.add(s, "region_key", "string", "cell-data array with the region id of each tetrahedron "
          "(auto: gmsh:physical, region, ...)", sets=(read_mesh, "region_key"))
    t.add(s, "reference_surfaces", "namemap", "closed reference surface of each organ, LABEL:FILE pairs, "
          "e.g. 2:prostate.stl,3:bladder.stl", {})
    t.add(s, "moving_image", "path", "intensity image of the moving anatomy, to warp (optional; it must cover "
          "half of the moving labels, all of them or a WARNING says how much of warped_image is fill)")
    t.add(s, "dicom_series", "strings", "Series Instance UIDs: in an image given as a DICOM folder of several "
          "series, the one to read (a folder of one series needs none)", sets=(RegistrationInputs, "dicom_series"))
    t.add(s, "landmarks", "path", "points in the moving image (mm) to carry over: .csv (header x,y,z), "
          "Slicer .fcsv or .mrk.json, elastix .txt/.pts")
    t.add(s, "csv_coordinates", "choice", "coordinates of the CSV landmark files read (-taoreg_landmarks, "
          "-taoreg_reference_landmarks, -taoreg_landmark_pairs, -taoreg_apply_landmarks) and written (landmarks.csv, "
          "apply's -taoreg_moved_landmarks): LPS (ITK's, as every other file) or RAS (x and y negated; Slicer's "
          ".fcsv and .mrk.json say their own)", choices=CSV_SYSTEMS,
          sets=(RegistrationInputs, "csv_coordinates"))
    t.add(s, "reference_landmarks", "path", "the same landmarks in the reference image, in the same order, "
          "to measure the registration's error at them (not used by the fit)")

    s = "roles"  # what each label is
    t.add(s, "organs", "labels", "labels matched and estimated (with a mesh: which of the reference surfaces)",
          default_text="all labels except tissue and fixed (with a mesh: every reference surface)",
          sets=(R, "organs"))
    t.add(s, "tissue_label", "int", "region whose E stays at E0 and so fixes the scale of E and F",
          default_text="the largest label other than 0 that is neither an organ nor fixed (label 0 when no "
          "other is left, as in a 0/1 mask; refused where label 0 is larger and surrounds the organs more)",
          sets=(R, "tissue_label"))
    t.add(s, "fixed_labels", "labels", "regions whose nodes do not move (bone), e.g. 5,6", sets=(M, "fixed_labels"))
    t.add(s, "fix_outer_boundary", "bool", "also fix the nodes of the outer boundary of the mesh",
          sets=(M, "fix_outer_boundary"))
    t.add(s, "force_labels", "labels", "organs that carry estimated loads (the others are passive)",
          default_text="all organs", sets=(R, "force_labels"))
    t.add(s, "estimate_labels", "labels", "regions whose E is estimated", default_text="all organs",
          sets=(R, "estimate_labels"))
    t.add(s, "estimate_poisson", "labels", "regions whose Poisson ratio is estimated too (any free region, "
          "the tissue's included)", default_text="none", sets=(R, "estimate_poisson"))

    s = "meshing"  # the mesh made from the moving labels
    t.add(s, "margin", "real", "margin of tissue meshed around the organs (mm)", default_text="the whole image",
          sets=(G, "margin_mm"))
    t.add(s, "mesh_size", "real", "largest tetrahedron (circumradius, mm) of the mesh made from the labels",
          sets=(G, "size_mm"))
    t.add(s, "mesh_size_tissue", "real", "largest tetrahedron (circumradius, mm) of the tissue between and "
          "around the organs and of the fixed regions, remeshed by gmsh so that the tetrahedra grow to it "
          "with the distance from the organs (the mesh size: CGAL's uniform mesh)",
          default_text="3 x the mesh size (a graded mesh)",
          sets=(G, "tissue_size_mm"))
    t.add(s, "mesh_grading_band", "real", "graded mesh: distance (mm) from the organ surfaces within which "
          "the tissue keeps the organs' element size", sets=(G, "grading_band_mm"))
    t.add(s, "mesh_grading_rate", "real", "graded mesh: growth of the tissue's element edge (mm) per mm of "
          "distance beyond the band", sets=(G, "grading_rate"))
    t.add(s, "mesh_max_tets", "int", "most tetrahedra of the mesh made from the labels: a larger one is made "
          "again with all sizes grown (0: no bound)", sets=(G, "max_tets"))
    t.add(s, "mesh_facet_distance", "real", "largest distance of a mesh face from the label surface "
          "(mm; 0: half the smallest voxel spacing)", default_text="half the smallest voxel spacing",
          sets=(G, "facet_distance_mm"))
    t.add(s, "mesh_exude_bound", "real", "smallest dihedral angle (degrees) CGAL's sliver exuder "
          "aims at (0: improve for as long as it can, slower)", sets=(G, "exude_bound"))

    s = "physics"  # the material
    t.add(s, "E0", "labelmap", "Young's modulus in kPa per region: a default and/or LABEL:VALUE pairs, "
          "e.g. 10,3:30", sets=(M, "E0"))
    t.add(s, "poisson", "labelmap", "Poisson ratio per region, same syntax as -taoreg_E0", sets=(M, "poisson"))
    t.add(s, "material", "choice", "linear elasticity, or a compressible neo-Hookean material (finite "
          "strain; Newton by PETSc SNES, its options under -hyper_)", choices=MATERIALS, sets=(M, "material"))
    t.add(s, "poisson_min", "real", "lower bound of an estimated Poisson ratio", sets=(R, "poisson_min"))
    t.add(s, "poisson_max", "real", "upper bound of an estimated Poisson ratio (< 0.5)", sets=(R, "poisson_max"))
    t.add(s, "E_min", "labelmap", "lower bound of E in kPa per region (> 0)", sets=(R, "E_min"))
    t.add(s, "E_max", "labelmap", "upper bound of E in kPa per region", sets=(R, "E_max"))

    s = "loads"  # the loads estimated
    t.add(s, "loads", "choice", "load model: nodal forces at every surface node of the loaded organs (the seed), "
          "a pressure on each loaded organ's wall (a few parameters per organ), or a smooth traction field on the "
          "walls", choices=LOADS, sets=(R, "loads"))
    t.add(s, "pressure_modes", "int", "pressure loads: how many of each wall's smoothest pressure distributions "
          "are estimated (1: a uniform pressure per organ; more: its variation over the wall)",
          sets=(R, "pressure_modes"))
    t.add(s, "load_selection", "bool", "pressure loads: choose from the data which walls carry loads and in how "
          "many modes (1, 4 or pressure_modes; the least BIC of the surface residuals at the initial guess); "
          "0: every wall of force_labels in pressure_modes modes (off with force_penalty or energy_penalty)",
          sets=(R, "load_selection"))
    t.add(s, "boundary_modes", "int", "pressure loads: also a traction on the mesh's free outer boundary in "
          "this many of its smoothest distributions, 3 components each (0: none; motion driven from outside)",
          sets=(R, "boundary_modes"))
    t.add(s, "traction_smoothing", "real", "traction loads: gamma of the smoothness prior gamma/2 int |grad t|^2 "
          "over the walls (mm^2/kPa^2)", sets=(R, "traction_smoothing"))
    t.add(s, "force_scale", "real", "unit of the load parameters in the optimization variables, mN for "
          "nodal forces, kPa for pressures (0: the RMS of the initial guess's)", sets=(R, "force_scale"))
    t.add(s, "init", "choice", "initial forces: reactions to the closest-point displacements "
          "(seed section 2.2), or zero", choices=INITS, sets=(R, "init"))
    t.add(s, "init_smoothing", "int", "smoothing iterations of the closest-point displacements of the "
          "initial guess along the surfaces (0: none)", sets=(R, "init_smoothing"))

    s = "objective"  # what the fit minimizes
    t.add(s, "weights", "choice", "weight of a surface node: 1 (the seed) or its share of the "
          "organ's surface area", choices=WEIGHTS, sets=(R, "weights"))
    t.add(s, "distance_spacing", "real", "grid spacing of the distance maps (mm)", sets=(R, "distance_spacing"))
    t.add(s, "distance_margin", "real", "margin of the distance-map grids around each reference surface (mm)",
          sets=(R, "distance_margin"))
    t.add(s, "contour_uncertainty", "real", "how well the organ contours are known (mm): the fit stops "
          "once the RMS surface distance is that small (the discrepancy principle; 0: fit to rms_tol), and the "
          "uncertainty of E is scaled by it at least", default_text="half the smallest voxel spacing of the "
          "reference labels; 0 with reference surfaces", sets=(R, "contour_uncertainty"))
    t.add(s, "force_penalty", "real", "alpha of the force penalty alpha/2 sum |F_v|^2 (mm^2/mN^2; 0: none)",
          sets=(R, "force_penalty"))
    t.add(s, "energy_penalty", "real", "beta of the elastic-energy penalty beta/2 F.u (mm^2 per mN mm; "
          "0: none): prefers the least-energy deformation that explains the shapes", sets=(R, "energy_penalty"))
    t.add(s, "reference_image", "path", "intensity image of the reference anatomy: with -taoreg_moving_image, "
          "an image term in the objective (its options: -taoreg_image_*)")
    t.add(s, "image_weight", "real", "weight of the image term (mm^2: its value when the mean squared difference "
          "is twice the moving image's variance, or when no voxel correlates)", sets=(R, "image_weight"))
    t.add(s, "image_metric", "choice", "image term: sum of squared differences, or local normalized "
          "cross-correlation", choices=IMAGE_METRICS, sets=(R, "image_metric"))
    t.add(s, "image_exclude", "labels", "regions whose voxels the image term leaves out (none: every region "
          "but the fixed ones)", default_text="the organs (their interior flat, as the seed made it)",
          sets=(R, "image_exclude"))
    t.add(s, "image_margin", "real", "the image term takes the voxels within this distance (mm) of an organ's "
          "surface (0: every voxel in the mesh)", sets=(R, "image_margin"))
    t.add(s, "image_smoothing", "real", "Gaussian sigma (mm) applied to both intensity images before the image "
          "term compares them (0: none)", sets=(R, "image_smoothing"))
    t.add(s, "image_window", "real", "lncc: Gaussian sigma (mm) of the local windows", sets=(R, "image_window"))
    t.add(s, "landmark_pairs", "string", "MOVING,REFERENCE: two landmark files (.csv, .fcsv, .mrk.json, elastix) "
          "of the same points in both images, paired in order: a term |x + u(x) - y|^2 per pair in the objective")
    t.add(s, "pair_weight", "real", "weight of each landmark pair (as many surface nodes at the same distance)",
          sets=(R, "pair_weight"))

    s = "optimizer"  # how the fit runs and stops
    t.add(s, "gradient", "choice", "gradient by one adjoint solve, or by one solve per "
          "parameter (the seed's Eq. 7-8, slow; for checks)", choices=GRADIENTS, sets=(R, "gradient"))
    t.add(s, "alternate", "bool", "alternate load and elasticity phases (seed section 2.2); "
          "0 optimizes all parameters jointly", default_text="1 with nodal loads, 0 with pressures",
          sets=(O, "alternate"))
    t.add(s, "alternate_its", "int", "TAO iterations per phase of the alternating scheme", sets=(O, "alternate_its"))
    t.add(s, "alternate_cycles", "int", "maximum number of force+elasticity cycles", sets=(O, "alternate_cycles"))
    t.add(s, "alternate_rtol", "real", "stop when a cycle improves the objective by less than this (relative)",
          sets=(O, "alternate_rtol"))
    t.add(s, "rms_tol", "real", "stop when the RMS surface distance falls below this (mm)", sets=(O, "rms_tol"))
    t.add(s, "E_gauss_newton", "bool", "start each E phase's BLMVM from the Gauss-Newton Hessian "
          "of Phi in E (one sensitivity solve per estimated E; 0: BLMVM's own scaling)", sets=(O, "E_gauss_newton"))
    t.add(s, "step_bound", "real", "a Gauss-Newton start's step changes no scaled parameter by more than this "
          "(Levenberg-Marquardt damping; 0: no bound)", default_text="0.25 with the neo-Hookean material, "
          "none with the linear one", sets=(O, "step_bound"))
    t.add(s, "undetermined", "choice", "an E (or Poisson ratio) the data do not determine (at a bound, or its "
          "sd at least its value): report it as such, or refit: hold it at its E0 (the tissue's by default) and "
          "restart the fit over the rest (at most twice)", choices=UNDETERMINED, sets=(R, "undetermined"))
    t.add(s, "restart", "path", "resume from this checkpoint.h5 (written after every phase in the "
          "output folder) with the same inputs and options")
    t.add(s, "restart_changes", "bool", "resume even when the checkpoint's run had other settings or other input files "
          "(they are listed; 0: refuse)", False)

    s = "solver"  # the elasticity solver
    t.add(s, "partition", "choice", "how nodes are split over ranks: PETSc MatPartitioning "
          "(-part_mat_partitioning_type) or recursive coordinate bisection", choices=PARTITIONS,
          sets=(M, "partition"))
    t.add(s, "factor_memory_share", "real", "K is solved by a Cholesky factorization when the factor's "
          "predicted memory fits this share of the machine's RAM, by CG + GAMG beyond "
          "(-elast_ksp_type/-elast_pc_type override both)", sets=(M, "factor_memory_share"))
    t.add(s, "direct_max_tets", "int", "instead of the memory rule: meshes up to this size are factored, "
          "larger ones solved by CG + GAMG", default_text="by the memory rule", sets=(M, "direct_max_tets"))
    t.add(s, "lag_pc", "bool", "through an E phase, precondition CG with the factor of an earlier E "
          "(0: refactor at every new E)", sets=(O, "lag_pc"))
    t.add(s, "lag_max_its", "int", "refactor when the lagged factor would need more CG iterations than "
          "this (bounded from the E ratios)", sets=(O, "lag_max_its"))
    t.add(s, "galerkin", "bool", "with pressure loads and the linear material, fit on the Galerkin model of "
          "the full model's own solutions and solve K only at the fit's points, in rounds, until the full "
          "model agrees (0: solve K at every evaluation)", sets=(O, "galerkin"))

    s = "outputs"  # the results written
    t.add(s, "outside_mesh", "choice", "the displacement fields beyond the mesh: the nearest simulated "
          "voxel's displacement (continuous), or zero", OUTSIDE_MESH[0], OUTSIDE_MESH)
    t.add(s, "image_format", "choice", "format of the result images (displacement, warped_labels, ...): NIfTI, "
          "NRRD or MetaImage", choices=IMAGE_FORMATS, sets=(ImageRegistration.write, "image_format"))
    t.add(s, "default_value", "real", "the value of the warped image's voxels that the map takes outside the "
          "image (register: warped_image; apply: -taoreg_apply_image; a label map always gets 0)",
          default_text="the image's minimum", sets=(RegistrationInputs, "default_value"))
    t.add(s, "report", "bool", "write report.png (slices before and after, convergence)",
          sets=(ImageRegistration.write, "report"))
    t.add(s, "vtu", "bool", "also write result.vtu: the mesh and its fields in one VTK file",
          sets=(ImageRegistration.write, "vtu"))

    s = "apply"  # -taoreg_mode apply: a result applied to other data
    t.add(s, "transform", "path", "a registration's result folder (its displacement field for images, its FE "
          "map result.h5 for points), or a field file alone, transform.h5 or displacement.nii.gz (images only)")
    t.add(s, "apply_image", "path", "an intensity image of the moving anatomy to resample onto the reference grid")
    t.add(s, "apply_labels", "path", "a label map of the moving anatomy to resample onto the reference grid")
    t.add(s, "apply_landmarks", "path", "points of the moving anatomy to carry to the reference by x + u(x) "
          "(.csv, .fcsv, .mrk.json, elastix .txt/.pts)")
    t.add(s, "warped_image", "string", "file name (in -taoreg_output) of the resampled image; its extension "
          "chooses the format: .nii.gz, .nrrd, .mha, .nii", "warped_image.nii.gz")
    t.add(s, "warped_labels", "string", "file name of the resampled label map, as -taoreg_warped_image",
          "warped_labels.nii.gz")
    t.add(s, "moved_landmarks", "string", "file name of the carried points: .csv gets the table of a "
          "registration's landmarks.csv, .fcsv/.mrk.json/.txt the moved points in that format", "landmarks.csv")
    t.add(s, "interpolator", "choice", "how -taoreg_apply_image is resampled: linear, nearest neighbour or cubic "
          "B-spline (a label map always nearest)", INTERPOLATORS[0], INTERPOLATORS)

    s = "forward"  # -taoreg_mode forward: one simulation
    t.add(s, "pressure", "labelmap", "forward: pressure in kPa on the boundary of a region, pushing it outwards "
          "(inflating it), e.g. 2:1.5", {})
    t.add(s, "nodal_forces", "path", "forward: CSV with header node,fx,fy,fz (node index in the mesh file, "
          "force in mN)")
    return t


OPTIONS = taoreg_options()

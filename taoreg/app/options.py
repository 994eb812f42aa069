"""taoreg's application options: one typed table, read from the PETSc options database.

Every option lives under the prefix ``-taoreg_``.  Values are parsed here, so every
malformed value gives the same kind of one-line message naming the option.  An
option that is not in the table, or that was given but never read by the run, is an
error: a misspelled option must not be silently ignored.
"""
import difflib
import math
from dataclasses import dataclass

from petsc4py import PETSc

from ..errors import InputError as _InputError
from ..fem.solver import DIRECT_MAX_TETS, LAG_MAX_ITS
from ..labels import lookup  # noqa: F401 (re-exported for the tests until the table moves)
from ..mesh.labels import EXUDE_BOUND


def InputError(message):  # noqa: N802 - every rank parses the same options: collective
    return _InputError(message, collective=True)

PREFIX = "taoreg_"


@dataclass(frozen=True)
class Option:
    name: str  # without the -taoreg_ prefix
    kind: str  # one of PARSERS
    default: object
    help: str
    section: str
    choices: tuple = ()
    default_text: str = None  # how -help shows a default that is not a plain value


def _table():
    S = []

    def add(section, name, kind, default, help, choices=(), default_text=None):
        S.append(Option(name, kind, default, help, section, tuple(choices), default_text))

    g = "general"
    add(g, "mode", "choice", "register", "what to run: a registration, or one forward simulation",
        ("register", "forward"))
    add(g, "output", "path", "out", "output folder (created if missing)")
    add(g, "label_names", "namemap", {}, "names of labels in messages and reports, e.g. 1:prostate,2:bladder")
    add(g, "debug", "bool", False, "show the traceback of an error")
    add(g, "quiet", "bool", False, "print no progress lines")

    m = "mesh"
    add(m, "moving_mesh", "path", None, "tetrahedral mesh of the moving anatomy (.msh, .vtu, .xdmf; mm)")
    add(m, "region_key", "string", "auto",
        "cell-data array with the region id of each tetrahedron (auto: gmsh:physical, region, ...)")
    add(m, "partition", "choice", "petsc", "how nodes are split over ranks: PETSc MatPartitioning "
        "(-part_mat_partitioning_type) or recursive coordinate bisection", ("petsc", "rcb"))

    add(m, "direct_max_tets", "int", DIRECT_MAX_TETS, "meshes up to this size are solved by a Cholesky factorization "
        "by default, larger ones by CG + GAMG (-elast_ksp_type/-elast_pc_type override both)")

    p = "physics"
    add(p, "E0", "labelmap", {None: 10.0},
        "Young's modulus in kPa per region: a default and/or LABEL:VALUE pairs, e.g. 10,3:30")
    add(p, "poisson", "labelmap", {None: 0.45}, "Poisson ratio per region, same syntax as -taoreg_E0")
    add(p, "fixed_labels", "labels", (), "regions whose nodes do not move (bone), e.g. 5,6")
    add(p, "fix_outer_boundary", "bool", False, "also fix the nodes of the outer boundary of the mesh")

    i = "images"
    add(i, "moving_labels", "path", None, "label image of the moving anatomy (NIfTI, MetaImage, NRRD)")
    add(i, "reference_labels", "path", None, "label image of the reference anatomy")
    add(i, "moving_image", "path", None, "intensity image of the moving anatomy, to warp (optional)")
    add(i, "landmarks", "path", None, "CSV with header x,y,z: points in the moving image (mm) to carry over")
    add(i, "organs", "labels", None, "labels matched and estimated", default_text="all labels except tissue and fixed")
    add(i, "margin", "real", 10.0, "margin of tissue meshed around the organs (mm)")
    add(i, "mesh_size", "real", 4.0, "largest tetrahedron (circumradius, mm) of the mesh made from the labels")
    add(i, "mesh_facet_distance", "real", 0.0, "largest distance of a mesh face from the label surface "
        "(mm; 0: half the smallest voxel spacing)")
    add(i, "mesh_exude_bound", "real", EXUDE_BOUND, "smallest dihedral angle (degrees) CGAL's sliver exuder "
        "aims at (0: improve for as long as it can, slower)")
    add(i, "report", "bool", True, "write report.png (slices before and after, convergence)")

    r = "registration"
    add(r, "reference_surfaces", "namemap", {},
        "closed reference surface of each organ, LABEL:FILE pairs, e.g. 2:prostate.stl,3:bladder.stl")
    add(r, "tissue_label", "int", -1,
        "region whose E stays at E0 and so fixes the scale of E and F", default_text="-1: the largest "
        "region that is neither an organ nor fixed")
    add(r, "estimate_labels", "labels", None, "regions whose E is estimated", default_text="all organs")
    add(r, "force_labels", "labels", None, "organs whose surface nodes carry estimated forces",
        default_text="all organs")
    add(r, "E_min", "labelmap", {None: 0.1}, "lower bound of E in kPa per region (> 0)")
    add(r, "E_max", "labelmap", {None: 1e4}, "upper bound of E in kPa per region")
    add(r, "weights", "choice", "unit", "weight of a surface node: 1 (the seed) or its share of the "
        "organ's surface area", ("unit", "area"))
    add(r, "distance_spacing", "real", 1.0, "grid spacing of the distance maps (mm)")
    add(r, "distance_margin", "real", 10.0, "margin of the distance-map grids around each reference surface (mm)")
    add(r, "init", "choice", "distance", "initial forces: reactions to the closest-point displacements "
        "(seed section 2.2), or zero", ("distance", "zero"))
    add(r, "gradient", "choice", "adjoint", "gradient by one adjoint solve, or by one solve per "
        "parameter (the seed's Eq. 7-8, slow; for checks)", ("adjoint", "jacobian"))
    add(r, "alternate", "bool", True, "alternate force and elasticity phases (seed section 2.2); "
        "0 optimizes all parameters jointly")
    add(r, "alternate_its", "int", 5, "TAO iterations per phase of the alternating scheme")
    add(r, "alternate_cycles", "int", 20, "maximum number of force+elasticity cycles")
    add(r, "alternate_rtol", "real", 1e-3, "stop when a cycle improves the objective by less than this (relative)")
    add(r, "rms_tol", "real", 1e-3, "stop when the RMS surface distance falls below this (mm)")
    add(r, "force_penalty", "real", 0.0, "alpha of the force penalty alpha/2 sum |F_v|^2 (mm^2/mN^2; 0: none)")
    add(r, "energy_penalty", "real", 0.0, "beta of the elastic-energy penalty beta/2 F.u (mm^2 per mN mm; "
        "0: none): prefers the least-energy deformation that explains the shapes")
    add(r, "init_smoothing", "int", 5, "smoothing iterations of the closest-point displacements of the "
        "initial guess along the surfaces (0: none)")
    add(r, "restart", "path", None, "resume from this checkpoint.h5 (written after every phase in the "
        "output folder) with the same inputs and options")
    add(r, "E_gauss_newton", "bool", True, "start each E phase's BLMVM from the Gauss-Newton Hessian "
        "of Phi in E (one sensitivity solve per estimated E; 0: BLMVM's own scaling)")
    add(r, "lag_pc", "bool", True, "through an E phase, precondition CG with the factor of an earlier E "
        "(0: refactor at every new E)")
    add(r, "lag_max_its", "int", LAG_MAX_ITS, "refactor when the lagged factor would need more CG iterations than "
        "this (bounded from the E ratios)")
    add(r, "force_scale", "real", 0.0, "force unit of the optimization variables in mN (0: the RMS "
        "nodal force of the initial guess)")

    f = "forward"
    add(f, "pressure", "labelmap", {},
        "forward: pressure in kPa on the boundary of a region, pushing it outwards (inflating it), e.g. 2:1.5")
    add(f, "nodal_forces", "path", None,
        "forward: CSV with header node,fx,fy,fz (node index in the mesh file, force in mN)")
    return S


OPTIONS = {o.name: o for o in _table()}


# ---------------------------------------------------------------- parsing of values
def _finite(name, text):
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"option -{name}: '{printable(text)}' is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"option -{name}: '{text}' is not a finite number")
    return v


def _int(name, text):
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"option -{name}: '{printable(text)}' is not an integer") from None
    if abs(value) >= 2**31:  # PETSc's integers are 32-bit
        raise InputError(f"option -{name}: {text} is too large")
    return value


def _bool(name, text):
    t = text.strip().lower()
    if t in ("", "1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise InputError(f"option -{name}: '{printable(text)}' is not true or false")


def printable(text, limit=60):
    """Text safe to show on one line: control characters escaped, long values cut."""
    out = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    return out if len(out) <= limit else out[:limit] + "..."


def _items(text):
    return [t.strip() for t in text.split(",") if t.strip()]


def _labels(name, text):
    if text.strip().lower() in ("", "none"):
        return ()
    return tuple(_int(name, t) for t in _items(text))


def _labelmap(name, text):
    """'10,3:30' -> {None: 10.0, 3: 30.0}; None is the value for every other label."""
    out = {}
    for item in _items(text):
        if ":" in item:
            k, v = item.split(":", 1)
            out[_int(name, k.strip())] = _finite(name, v.strip())
        else:
            if None in out:
                raise InputError(f"option -{name}: two default values in '{text}'")
            out[None] = _finite(name, item)
    return out


def _namemap(name, text):
    out = {}
    for item in _items(text):
        if ":" not in item:
            raise InputError(f"option -{name}: '{item}' is not LABEL:NAME")
        k, v = item.split(":", 1)
        out[_int(name, k.strip())] = v.strip()
    return out


def _reals(name, text):
    return tuple(_finite(name, t) for t in _items(text))


PARSERS = {
    "bool": _bool,
    "int": _int,
    "real": _finite,
    "string": lambda name, text: text,
    "path": lambda name, text: text,
    "choice": None,  # checked against Option.choices
    "labels": _labels,
    "labelmap": _labelmap,
    "namemap": _namemap,
    "reals": _reals,
}


def _format_default(opt):
    if opt.default_text:
        return opt.default_text
    d = opt.default
    if d is None:
        return "(none)"
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, dict):
        if not d:
            return "(none)"
        return ",".join(f"{v:g}" if k is None else f"{k}:{v:g}" if isinstance(v, float) else f"{k}:{v}"
                        for k, v in d.items())
    if isinstance(d, tuple):
        return ",".join(str(x) for x in d) if d else "(none)"
    return str(d)


class AppOptions:
    """Typed access to one table of options under one prefix; remembers what the run read."""

    def __init__(self, db=None, table=None, prefix=PREFIX, mode_option="mode"):
        self.db = db if db is not None else PETSc.Options()
        self.table = OPTIONS if table is None else table
        self.prefix = prefix
        self.mode_option = mode_option
        self.read = set()

    def given(self, name):
        """True when the user gave the option (on the command line or in an options file)."""
        self._spec(name)
        return self.db.hasName(self.prefix + name)

    def __getitem__(self, name):
        opt = self._spec(name)
        self.read.add(name)
        key = self.prefix + name
        if not self.db.hasName(key):
            return opt.default
        text = self.db.getString(key, "")
        text = "" if text is None else str(text)
        if opt.kind == "choice":
            if text not in opt.choices:
                raise InputError(f"option -{key}: '{printable(text)}' is not one of {', '.join(opt.choices)}")
            return text
        if opt.kind in ("path", "string", "int", "real", "labelmap", "namemap", "reals") and text == "":
            raise InputError(f"option -{key} needs a value")
        return PARSERS[opt.kind](key, text)

    def _spec(self, name):
        try:
            return self.table[name]
        except KeyError:
            raise KeyError(f"taoreg bug: option {name} is not in the table") from None

    def given_names(self):
        try:
            names = self.db.getAll()
        except UnicodeDecodeError:  # e.g. from PETSC_OPTIONS
            raise InputError("an option is not valid UTF-8 text") from None
        return sorted(k[len(self.prefix):] for k in names if k.startswith(self.prefix))

    def check_known(self):
        """Refuse options under our prefix that are not in the table, suggesting the closest name."""
        for name in self.given_names():
            if name not in self.table:
                close = difflib.get_close_matches(name, self.table, n=1)
                hint = f" (did you mean -{self.prefix}{close[0]}?)" if close else ""
                raise InputError(f"unknown option -{self.prefix}{printable(name)}{hint}; -help lists the options")

    def check_used(self):
        """Refuse options that were given but that this run never read (they would do nothing).

        Collective: an option counts as read when any rank read it (rank 0 alone reads the
        input options), so that every rank comes to the same verdict."""
        read = set().union(*PETSc.COMM_WORLD.tompi4py().allgather(set(self.read)))
        for name in self.given_names():
            if name in self.table and name not in read:
                where = ""
                if self.mode_option in self.table:
                    mode = self.db.getString(self.prefix + self.mode_option, self.table[self.mode_option].default)
                    where = f" (-{self.prefix}{self.mode_option} {mode})"
                raise InputError(f"option -{self.prefix}{name} was given but is not used by this run"
                                 f"{where}; remove it")


HELP_INTRO = [
    "taoreg options (tuning of the PETSc objects follows, under their own prefixes:",
    "  -elast_ksp_*/-elast_pc_* for the elasticity solver, -prescribed_* for systems with",
    "  prescribed displacements, -tao_* for the optimizer, -part_* for the partitioner):"]


def help_table(table=None, prefix=PREFIX, intro=HELP_INTRO):
    """An option table, grouped by section, as printed by -help."""
    table = OPTIONS if table is None else table
    lines = list(intro) + [""]
    width = max(len(o.name) for o in table.values()) + len(prefix) + 2
    section = None
    for opt in table.values():
        if opt.section != section:
            section = opt.section
            lines.append(f"  [{section}]")
        kind = "|".join(opt.choices) if opt.kind == "choice" else opt.kind
        lines.append(f"  -{prefix + opt.name:<{width}} <{kind}> default {_format_default(opt)}")
        lines.append(f"  {'':<{width + 1}} {opt.help}")
    return "\n".join(lines)

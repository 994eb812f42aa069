"""The settings of a registration, in one frozen dataclass with its defaults.

These dataclasses are the one source of taoreg's defaults: the command line's option table
(taoreg.app.table) takes each option's default from the field it sets.  A field of a
nested settings object is set by name through replace():

    RegistrationSettings().replace(fixed_labels=(5,), alternate_cycles=10, energy_penalty=0.1)

Checks run when an object is made, and raise InputError naming the parameter: the type and
range of every field (taoreg.labels.check_*), and E_min <= E0 <= E_max where that can be
told without a mesh.  They depend on the values alone, so on every rank alike (collective).
check_regions(regions, source) refuses, where a registration meets its mesh (and, from
label images, before the meshing, with the regions the mesh will have), a label of a
per-label setting that is no region of it.
"""
from dataclasses import dataclass, field, fields, is_dataclass, replace

from ..errors import InputError
from ..fem.forward import ModelSettings
from ..labels import (check_flag, check_label_list, check_label_value, check_labelmap, check_names, check_number, check_regions,
                      lookup_or_none)
from .determined import UNDETERMINED
from .image import IMAGE_METRICS
from .initial import INITS
from .loads import LOADS
from .optimizer import OptimizerSettings
from .problem import GRADIENTS
from .surfaces import WEIGHTS


@dataclass(frozen=True)
class RegistrationSettings:
    """Everything a registration of organ surfaces needs besides its inputs.

    model: the elastic model (E0, poisson, fixed_labels, ...); optimizer: how the parameters
    are optimized (alternate, rms_tol, ...).  The registration itself:

    - organs: the labels matched and estimated (None: every reference surface given, or
      for label images every label but the tissue and the fixed ones);
    - tissue_label: the region whose E stays at E0, which fixes the scale of E and F (None:
      the largest region that is neither an organ nor fixed);
    - estimate_labels, force_labels: regions whose E is estimated, organs that carry loads
      (None: all organs; an organ without loads is passive);
    - loads: the load model (taoreg.inverse.loads): "nodal" (the seed's forces at every
      surface node of the loaded organs) or "pressure" (a pressure on each loaded organ's
      wall, in pressure_modes of its smoothest distributions over it, 1: uniform) or
      "traction" (a traction field on the walls, its smoothness prior's weight
      traction_smoothing, mm^2/kPa^2);
    - load_selection: with pressure loads, which walls carry loads and in how many modes is
      chosen from the data (taoreg.inverse.selection; walls named in force_labels keep a
      load); False: every wall of force_labels in pressure_modes modes;
    - boundary_modes: with pressure loads, a traction on the mesh's free outer boundary too,
      in that many of its smoothest distributions, 3 components each (0: none; the motion
      driven from outside the mesh, which E would absorb otherwise; taoreg.inverse.walls);
    - E_min, E_max: labelmaps of the bounds of E (kPa), E_min > 0;
    - estimate_poisson: regions whose Poisson ratio is estimated too (K is linear in lambda
      and mu, taoreg.fem.stiffness), within [poisson_min, poisson_max], 0 <= min < max < 0.5;
    - weights: "unit" (w_v = 1, the seed) or "area" (the node's share of its organ's area);
    - distance_spacing, distance_margin: the grid of the distance maps (mm);
    - init: "distance" (the seed's initial forces, section 2.2) or "zero"; init_smoothing:
      smoothing iterations of the closest-point displacements behind them;
    - gradient: "adjoint" or "jacobian" (the seed's Eqs. 7-8, one solve per parameter);
    - force_penalty alpha, energy_penalty beta: Phi += alpha/2 sum |F_v|^2 + beta/2 F.u;
    - contour_uncertainty: how well the organ contours are known (mm; None: half the smallest
      voxel spacing of the reference labels, 0 with reference surfaces only): the fit stops
      once the RMS surface distance is that small (the discrepancy principle), and the
      uncertainty of E is scaled by it at least;
    - force_scale: the unit of the load parameters in the optimization variables (mN for
      nodal loads, kPa for pressures; 0: the RMS of the initial guess's);
    - label_names: {label: name} for messages and reports;
    - undetermined: what to do with an estimate the data do not determine at the end of the
      fit (taoreg.inverse.determined: at a bound, or sd >= its value): "report" it as such,
      or "refit": leave it out, held at its E0 (by default the tissue's value, the least
      informative assumption) or nu0, and restart the fit over the rest (at most twice).

    The further data terms (taoreg.inverse.image, taoreg.inverse.pairs), used when their
    inputs are given:

    - image_weight (mm^2): of the image term; image_metric: "ssd" or "lncc";
      image_exclude: regions whose voxels the image term leaves out (None: the organs, whose
      interior the seed replaced by its mean intensity; the fixed regions always);
      image_margin (mm): the voxels taken lie within it of an organ's surface (0: anywhere);
      image_smoothing: Gaussian sigma (mm) of both images before they are compared;
      image_window: the lncc window's Gaussian sigma (mm);
    - pair_weight: of each landmark pair (as many surface nodes).
    """

    model: ModelSettings = field(default_factory=ModelSettings)
    optimizer: OptimizerSettings = field(default_factory=OptimizerSettings)
    organs: tuple = None
    tissue_label: int = None
    estimate_labels: tuple = None
    estimate_poisson: tuple = ()  # the poisson variant: no better interior with the tissue's nu (README)
    poisson_min: float = 0.0
    poisson_max: float = 0.49
    force_labels: tuple = None
    loads: str = "pressure"  # the README's comparison: nodal forces fold elements and miss the interior
    pressure_modes: int = 9  # 1 misses a load on part of a wall (the partial variant), 4 its E
    traction_smoothing: float = 1.0
    load_selection: bool = True
    boundary_modes: int = 0
    E_min: dict = field(default_factory=lambda: {None: 0.1})
    E_max: dict = field(default_factory=lambda: {None: 1e4})
    weights: str = WEIGHTS[0]
    distance_spacing: float = 1.0
    distance_margin: float = 10.0
    init: str = INITS[0]
    init_smoothing: int = 5
    gradient: str = GRADIENTS[0]
    force_penalty: float = 0.0
    energy_penalty: float = 0.0
    force_scale: float = 0.0
    contour_uncertainty: float = None
    label_names: dict = field(default_factory=dict)
    image_weight: float = 3000.0  # tuned on seed 11 (README, The image term and landmark pairs)
    image_metric: str = IMAGE_METRICS[0]
    image_exclude: tuple = None
    image_margin: float = 10.0
    image_smoothing: float = 1.0
    image_window: float = 4.0
    pair_weight: float = 1000.0  # tuned on seed 11, as the image weight
    undetermined: str = UNDETERMINED[0]  # "report" until refit is measured better on the phantoms

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        for name, cls in (("model", ModelSettings), ("optimizer", OptimizerSettings)):
            if not isinstance(getattr(self, name), cls):
                raise InputError(f"`{name}` must be a {cls.__name__} (got {type(getattr(self, name)).__name__}); "
                                 f"its fields can be given by name instead", collective=True)
        for name, allowed in (("weights", WEIGHTS), ("init", INITS), ("gradient", GRADIENTS), ("loads", LOADS),
                              ("image_metric", IMAGE_METRICS), ("undetermined", UNDETERMINED)):
            if getattr(self, name) not in allowed:
                raise InputError(f"`{name}` must be one of {', '.join(allowed)} (got {getattr(self, name)!r})",
                                 collective=True)
        for name in ("organs", "estimate_labels", "force_labels", "image_exclude"):
            set_(name, check_label_list(getattr(self, name), name, none=True))
        set_("estimate_poisson", check_label_list(self.estimate_poisson, "estimate_poisson"))
        if self.tissue_label is not None:
            set_("tissue_label", check_label_value(self.tissue_label, "tissue_label"))
        set_("label_names", check_names(self.label_names, "label_names"))
        for name in ("E_min", "E_max"):
            set_(name, check_labelmap(getattr(self, name), name, low=0.0, low_open=True))
        set_("distance_spacing", check_number(self.distance_spacing, "distance_spacing", low=0.0, low_open=True))
        set_("image_window", check_number(self.image_window, "image_window", low=0.0, low_open=True))
        for name in ("distance_margin", "force_penalty", "energy_penalty", "force_scale", "traction_smoothing",
                     "image_weight", "image_smoothing", "image_margin", "pair_weight"):
            set_(name, check_number(getattr(self, name), name, low=0.0))
        set_("contour_uncertainty", check_number(self.contour_uncertainty, "contour_uncertainty", low=0.0, none=True))
        set_("init_smoothing", check_number(self.init_smoothing, "init_smoothing", low=0, integer=True))
        set_("load_selection", check_flag(self.load_selection, "load_selection"))
        set_("pressure_modes", check_number(self.pressure_modes, "pressure_modes", low=1, integer=True))
        set_("boundary_modes", check_number(self.boundary_modes, "boundary_modes", low=0, integer=True))
        self._check_boundary_modes()
        for name in ("poisson_min", "poisson_max"):
            set_(name, check_number(getattr(self, name), name, low=0.0, high=0.5, high_open=True))
        if not self.poisson_min < self.poisson_max:
            raise InputError(f"`poisson_min` and `poisson_max` must satisfy 0 <= min < max < 0.5 (got "
                             f"{self.poisson_min}, {self.poisson_max})", collective=True)
        self._check_moduli()

    def _check_boundary_modes(self):
        """Outer-boundary modes are columns of the pressure model's basis, on a free boundary."""
        if self.boundary_modes and self.loads != "pressure":
            raise InputError(f"`boundary_modes` needs `loads` pressure (got {self.loads})", collective=True)
        if self.boundary_modes and self.model.fix_outer_boundary:
            raise InputError("`boundary_modes` loads the outer boundary, which `fix_outer_boundary` fixes: "
                             "choose one", collective=True)

    def _check_moduli(self):
        """E_min <= E0 <= E_max, before any mesh: for every label whose bounds are given, for
        the estimated labels when they are known (estimate_labels, or else the organs), and
        otherwise for the defaults (the values of every label not listed), which an estimated
        organ takes unless it has its own."""
        E0, lo, hi = self.model.E0, self.E_min, self.E_max
        labels = sorted(set(lo) | set(hi), key=lambda l: -1 if l is None else l)
        for l in labels:
            if None in (bounds := (lookup_or_none(lo, l), lookup_or_none(hi, l))) or bounds[0] <= bounds[1]:
                continue
            at = "the defaults" if l is None else f"label {l}"
            raise InputError(f"`E_min` {bounds[0]:g} is above `E_max` {bounds[1]:g} for {at}", collective=True)
        estimated = self.estimate_labels if self.estimate_labels is not None else self.organs
        for l in ([None] if estimated is None else list(estimated)) + [l for l in labels if l is not None]:
            e, a, b = lookup_or_none(E0, l), lookup_or_none(lo, l), lookup_or_none(hi, l)
            if None not in (e, a, b) and not a <= e <= b:
                at = "(the default)" if l is None else f"of label {l}"
                raise InputError(f"`E0` {e:g} {at} is outside its bounds [`E_min` {a:g}, `E_max` {b:g}]",
                                 collective=True)

    def check_regions(self, regions, source):
        """Refuse a label of a per-label setting (E0, poisson, E_min, E_max, the label lists)
        that is not one of the regions of the mesh `source` (rank 0): its value would be
        ignored."""
        self.model.check_regions(regions, source, self.label_names)
        check_regions(regions, [(name, getattr(self, name)) for name in
                                ("E_min", "E_max", "estimate_labels", "force_labels", "estimate_poisson",
                                 "image_exclude")] + [("tissue_label", (self.tissue_label,))],
                      source, self.label_names)

    def replace(self, **changes):
        """A copy with the given fields changed, also fields of the nested settings (model,
        optimizer) by their own names."""
        return replace_nested(self, changes)


def setting_names(cls=RegistrationSettings):
    """The names replace() takes: the fields of cls and of its nested settings."""
    names = set()
    for f in fields(cls):
        default = f.default_factory() if callable(f.default_factory) else f.default
        names |= {f.name} | (setting_names(type(default)) if is_dataclass(default) else set())
    return names


def replace_nested(settings, changes):
    """dataclasses.replace that also reaches the fields of nested settings dataclasses; an
    unknown name is a TypeError, as for any unknown keyword argument."""
    own, nested = {}, {}
    names = {f.name: f for f in fields(settings)}
    children = [f.name for f in fields(settings) if is_dataclass(getattr(settings, f.name))]
    for key, value in changes.items():
        if key in names:
            own[key] = value
            continue
        for child in children:
            if key in {f.name for f in fields(getattr(settings, child))}:
                nested.setdefault(child, {})[key] = value
                break
        else:
            raise TypeError(f"{type(settings).__name__} has no setting {key!r}")
    for child, values in nested.items():
        own[child] = replace_nested(own.get(child, getattr(settings, child)), values)
    return replace(settings, **own) if own else settings

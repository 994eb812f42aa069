"""Which region plays which part in a registration: organs, tissue, estimated moduli, loads.

- organs: the regions matched to reference surfaces (and, by default, estimated and loaded);
- tissue: the region whose E stays at E0, which fixes the scale of E and F (a registration
  cannot tell (E, F) from (cE, cF): both give the same displacement);
- estimate: the regions whose E is estimated; force: the organs whose surface nodes carry
  forces (a matched organ without forces is passive); poisson: the regions whose Poisson
  ratio is estimated (any free region: nu has no scale to fix, so the tissue's may be too);
- fixed regions do not move, and so can be none of these.
"""
from dataclasses import dataclass

from ..errors import InputError
from ..labels import label_text


@dataclass(frozen=True)
class Roles:
    """The part each region label plays (sorted label tuples; tissue may be None)."""

    organs: tuple
    tissue: int
    estimate: tuple
    force: tuple
    poisson: tuple = ()  # the regions whose Poisson ratio is estimated


def largest_label(sizes, exclude=()):
    """The label of the largest size {label: size} not in `exclude` (None if there is none).

    The default tissue: the largest region that is neither an organ nor fixed, by voxel
    count in a label image or by volume in a mesh.  Ties go to the first label of `sizes`.
    """
    rest = {l: s for l, s in sizes.items() if l not in exclude}
    return max(rest, key=rest.get) if rest else None


def label_roles(sizes, organs, fixed_labels, tissue_label=None, estimate_labels=None, force_labels=None,
                names=None, estimate_poisson=()):
    """Check which region plays which part and return the Roles.

    sizes: {label: volume} of every region of the mesh; organs: the matched labels;
    tissue_label, estimate_labels, force_labels: as chosen (None: the defaults of
    RegistrationSettings); names: {label: name} for the messages.
    """
    labels = [int(l) for l in sizes]
    names = names or {}
    name = lambda l: label_text(l, names)  # noqa: E731
    for l in organs:
        if l not in labels:
            raise InputError(f"organ label {name(l)} (`reference_surfaces`) is not a region of the mesh "
                             f"(regions: {', '.join(map(str, labels))})")
        if l in fixed_labels:
            raise InputError(f"label {name(l)} is both an organ and fixed (`fixed_labels`)")
    free = [l for l in labels if l not in fixed_labels]
    tissue = _tissue(sizes, organs, fixed_labels, tissue_label, labels)
    estimate = list(organs) if estimate_labels is None else list(estimate_labels)
    for l in estimate:
        if l not in labels:
            raise InputError(f"`estimate_labels`: {l} is not a region of the mesh")
        if l in fixed_labels:
            raise InputError(f"`estimate_labels`: {name(l)} is fixed; its E has no effect")
    if tissue is not None and tissue in estimate:
        raise InputError(f"`estimate_labels` includes the tissue label {name(tissue)}, whose E "
                         f"fixes the scale; choose another `tissue_label` or estimate fewer")
    if all(l in estimate for l in free):
        raise InputError("the scale of E and F is not determined: (cE, cF) gives the same displacement, "
                         "so at least one region must keep its E0; remove one from `estimate_labels` "
                         "or set `tissue_label`")
    force = list(organs) if force_labels is None else list(force_labels)
    for l in force:
        if l not in labels:
            raise InputError(f"`force_labels`: {l} is not a region of the mesh")
    if not force:
        raise InputError("`force_labels` is empty: without forces nothing deforms")
    check_force_labels(force_labels, tissue, fixed_labels, names)
    for l in estimate_poisson or ():
        if l not in labels:
            raise InputError(f"`estimate_poisson`: {l} is not a region of the mesh")
        if l in fixed_labels:
            raise InputError(f"`estimate_poisson`: {name(l)} is fixed; its Poisson ratio has no effect")
    return Roles(tuple(sorted(organs)), None if tissue is None else int(tissue), tuple(sorted(estimate)),
                 tuple(sorted(force)), tuple(sorted(int(l) for l in estimate_poisson or ())))


def check_force_labels(force_labels, tissue, fixed_labels, names=None):
    """Refuse `force_labels` (as given; None: the organs) naming a fixed label or the tissue.

    A fixed region's nodes do not move, so a load on it does nothing; the tissue's E0 fixes
    the scale of E and F, and its walls are every organ's and the mesh's outer boundary:
    loads go on organs' walls.  Called before the meshing and again with the mesh's roles."""
    for l in force_labels or ():
        if l in fixed_labels:
            raise InputError(f"`force_labels` names {label_text(l, names or {})}, a fixed label (`fixed_labels`): "
                             f"its nodes do not move, so a load on it does nothing; name organs only")
        if tissue is not None and l == tissue:
            raise InputError(f"`force_labels` names {label_text(l, names or {})}, the tissue (`tissue_label`), whose "
                             f"E0 fixes the scale of E and F: loads go on the organs' walls; name organs only")


def _tissue(sizes, organs, fixed_labels, tissue_label, labels):
    if tissue_label is None:
        return largest_label(sizes, exclude=set(organs) | set(fixed_labels))
    if tissue_label not in labels:
        raise InputError(f"`tissue_label` {tissue_label} is not a region of the mesh")
    if tissue_label in fixed_labels:
        raise InputError(f"`tissue_label` {tissue_label} is fixed; the tissue must deform")
    return tissue_label

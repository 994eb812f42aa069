"""The interfaces written down (taoreg.inverse.interfaces): every data term and load model
conforms to its Protocol (isinstance, and each Protocol method present with a compatible
signature), every factory of the registries to its factory's; an object that lacks a member
or takes other arguments does not."""
import inspect
import types
from typing import Protocol

import numpy as np
import pytest
from petsc4py import PETSc

from taoreg.inverse import interfaces as api
from taoreg.inverse.dataterms import DATA_TERMS
from taoreg.inverse.image import ImageMisfit
from taoreg.inverse.loads import LOAD_MODELS, LOADS, NodalLoads, PressureLoads, TractionLoads
from taoreg.inverse.misfit import SurfaceMisfit
from taoreg.inverse.pairs import LandmarkPairs
from tests.inverse.test_dataterms import terms_setup
from tests.inverse.test_gradient import tiny_setup

pytestmark = pytest.mark.mpi

PAIRS = (np.array([[5.0, 5.0, 5.0], [6.0, 6.0, 7.0]]), np.array([[5.2, 5.1, 5.0], [6.1, 6.0, 7.2]]))


def members(protocol):
    """{name: the Protocol's function, or None for a data member} over its Protocol bases."""
    out = {}
    for cls in reversed(protocol.__mro__):
        if cls in (object, Protocol) or not getattr(cls, "_is_protocol", False):
            continue
        out.update({n: None for n in getattr(cls, "__annotations__", {})})
        out.update({n: f for n, f in vars(cls).items() if inspect.isfunction(f)
                    and (not n.startswith("_") or n == "__call__")})
    return out


def compatible(wanted, given):
    """Whether a callable of signature `given` can stand where `wanted` is called: the same
    parameters in the same positions, by name and kind (any name and either positional kind
    where `wanted` takes it by position only), a default wherever `wanted` has one, and any
    further parameters optional."""
    want, have = list(wanted.parameters.values()), list(given.parameters.values())
    if len(have) < len(want):
        return False
    by_position = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    for w, h in zip(want, have):
        same = h.kind in by_position if w.kind == w.POSITIONAL_ONLY else (w.name == h.name and w.kind == h.kind)
        if not same or (w.default is not w.empty and h.default is h.empty):
            return False
    return all(h.default is not h.empty or h.kind in (h.VAR_POSITIONAL, h.VAR_KEYWORD) for h in have[len(want):])


def protocol_signature(function):
    """The signature of a Protocol's method as its callers see it (without self)."""
    s = inspect.signature(function)
    return s.replace(parameters=list(s.parameters.values())[1:])


def conforms(obj, protocol):
    """isinstance against the runtime-checkable Protocol, and every method of it with a
    compatible signature (of the bound method: without self)."""
    if not isinstance(obj, protocol):
        return False
    return all(compatible(protocol_signature(f), inspect.signature(getattr(obj, n)))
               for n, f in members(protocol).items() if f is not None)


@pytest.fixture(scope="module")
def setups():
    comm = PETSc.COMM_WORLD.tompi4py()
    out = {loads: tiny_setup(comm, loads=loads) for loads in LOADS}
    out["terms"] = terms_setup(comm, images=True, pairs=PAIRS if comm.rank == 0 else None)
    return out


def test_the_load_models_conform(setups):
    models = {k: setups[k].params.loads for k in LOADS}
    assert [type(m) for m in models.values()] == [NodalLoads, PressureLoads, TractionLoads]
    for kind, m in models.items():
        assert m.kind == kind and m.unit in ("mN", "kPa")
        assert conforms(m, api.LoadModel), kind
        # the optional parts, as per_node and small say
        assert conforms(m, api.PerNodeLoads) == m.per_node, kind
        if m.small:
            assert conforms(m, api.SmallLoads), kind
    assert models["pressure"].small and not models["nodal"].small and not models["traction"].small


def test_the_data_terms_conform(setups):
    misfit = setups["terms"].misfit
    surface, terms = misfit.surface, misfit.terms
    assert isinstance(surface, SurfaceMisfit)
    assert [type(t) for t in terms] == [ImageMisfit, LandmarkPairs]
    assert conforms(surface, api.SurfaceTerm) and conforms(surface, api.DataTerm)
    for t in terms:
        assert conforms(t, api.DataTerm), t.name
        assert not isinstance(t, api.SurfaceTerm), t.name  # no RMS distances, no patch scores
    # value and name as DataMisfit reads them
    assert list(misfit.values) == ["surface", "image", "landmark_pairs"]
    assert misfit.values["surface"] == surface.value


def test_the_registries_hold_conforming_factories():
    assert tuple(LOAD_MODELS) == LOADS == ("nodal", "pressure", "traction")
    assert list(DATA_TERMS) == ["images", "landmark_pairs"]
    for registry, protocol in ((LOAD_MODELS, api.LoadModelFactory), (DATA_TERMS, api.DataTermFactory)):
        wanted = protocol_signature(protocol.__call__)
        for key, factory in registry.items():
            assert isinstance(factory, protocol), key
            assert compatible(wanted, inspect.signature(factory)), key


def test_a_member_missing_or_other_arguments_do_not_conform(setups):
    """The checks can fail: a copy of a load model or a data term without one member, or with
    a method that takes other arguments, is no LoadModel or DataTerm."""
    loads, image = setups["nodal"].params.loads, setups["terms"].misfit.terms[0]
    for obj, protocol in ((loads, api.LoadModel), (image, api.DataTerm)):
        names = members(protocol)
        whole = types.SimpleNamespace(**{n: getattr(obj, n) for n in names})
        assert isinstance(whole, protocol)  # the copy of every member passes ...
        for left_out in names:
            part = types.SimpleNamespace(**{n: getattr(obj, n) for n in names if n != left_out})
            assert not isinstance(part, protocol), left_out  # ... and one without any of them does not
    for name, wrong in (("apply", lambda c: None), ("gradient", lambda r, u, beta, alpha, c: None),
                        ("columns", lambda rhs, extra: None)):
        other = types.SimpleNamespace(**{n: getattr(loads, n) for n in members(api.LoadModel)})
        setattr(other, name, wrong)
        assert isinstance(other, api.LoadModel) and not conforms(other, api.LoadModel), name
    factory = protocol_signature(api.DataTermFactory.__call__)
    assert not compatible(factory, inspect.signature(lambda comm, settings, mesh, lm, pairs:
                                                     None))  # the pair term as it was: too few arguments
    assert not compatible(factory, inspect.signature(lambda comm, settings, mesh, lm, roles, nodes, data, log:
                                                     None))  # log needed

"""The elastic-model interface: both models conform to ElasticModel (and the neo-Hookean one to
NonlinearElasticModel), member by member and signature by signature, and what lacks a member
does not."""
import inspect
from types import SimpleNamespace

import numpy as np
import pytest

from taoreg.fem.forward import MATERIALS, ForwardModel, ModelSettings
from taoreg.fem.hyperelastic import HyperelasticModel
from taoreg.fem.model import ElasticModel, NonlinearElasticModel, make_model

IMPLEMENTATIONS = {"linear": ForwardModel, "neohookean": HyperelasticModel}


def protocols(protocol):
    """The protocol and the protocols it extends, the most basic first."""
    return [b for b in reversed(protocol.__mro__) if ElasticModel in b.__mro__]


def methods(protocol):
    """The methods a protocol asks for (its own and its bases'), by name."""
    out = {}
    for base in protocols(protocol):
        out.update({n: v for n, v in vars(base).items() if inspect.isfunction(v) and not n.startswith("_")})
    return out


def members(protocol):
    """Every member a protocol asks for: attributes, properties and methods."""
    names = set(methods(protocol))
    for base in protocols(protocol):
        names |= set(vars(base).get("__annotations__", {}))
        names |= {n for n, v in vars(base).items() if isinstance(v, property)}
    return sorted(names)


def incompatible(protocol, cls):
    """The protocol's methods that cls lacks or whose signature cannot be called as the
    protocol's: the same parameters in the same order and of the same kind, a default where
    the protocol has one, and any further parameter with a default."""
    bad = []
    for name, proto in methods(protocol).items():
        impl = getattr(cls, name, None)
        if not callable(impl):
            bad.append(name)
            continue
        want = list(inspect.signature(proto).parameters.values())
        have = list(inspect.signature(impl).parameters.values())
        ok = len(have) >= len(want) and all(
            h.name == w.name and h.kind == w.kind and (w.default is inspect.Parameter.empty
                                                       or h.default is not inspect.Parameter.empty)
            for w, h in zip(want, have))
        ok = ok and all(h.default is not inspect.Parameter.empty or h.kind in (h.VAR_POSITIONAL, h.VAR_KEYWORD)
                        for h in have[len(want):])
        if not ok:
            bad.append(name)
    return bad


def test_both_models_have_every_method_with_a_compatible_signature():
    assert set(IMPLEMENTATIONS) == set(MATERIALS)
    for cls in IMPLEMENTATIONS.values():
        assert incompatible(ElasticModel, cls) == [], cls
        for name in members(ElasticModel):  # properties and class attributes where the class has them
            if isinstance(getattr(ElasticModel, name, None), property):
                assert isinstance(getattr(cls, name, None), property), (cls, name)
    assert incompatible(NonlinearElasticModel, HyperelasticModel) == []
    assert HyperelasticModel.nonlinear and not ForwardModel.nonlinear


@pytest.mark.mpi
def test_the_models_of_make_model_conform(comm):
    from tests.helpers.meshes import box_mesh, on_rank0

    mesh = on_rank0(comm, box_mesh, (2, 2, 2), (2.0, 2.0, 2.0))
    fixed = mesh.points[:, 2] < 1e-9 if comm.rank == 0 else None
    for material, cls in IMPLEMENTATIONS.items():
        m = make_model(comm, mesh, fixed, ModelSettings(material=material))
        try:
            assert type(m) is cls
            assert isinstance(m, ElasticModel)
            # the members of a nonlinear model exist only where nonlinear is True
            assert isinstance(m, NonlinearElasticModel) == m.nonlinear == (material == "neohookean")
            m.set_E(np.full(len(m.labels), 10.0))
            assert isinstance(m, ElasticModel)
            assert m.labels.tolist() == [1] and np.array_equal(m.nu, m.poisson)
        finally:
            m.destroy()


def test_a_model_without_a_member_does_not_conform():
    """The checks can fail: an object with every member conforms, and without any one of them
    it does not; a method of another signature is found."""
    names = members(NonlinearElasticModel)
    assert {"solve", "solve_prescribed", "derivative_products", "lm", "nu", "state"} <= set(names)
    full = {n: (lambda *a, **k: None) for n in names}
    assert isinstance(SimpleNamespace(**full), NonlinearElasticModel)
    for name in names:
        partial = SimpleNamespace(**{n: v for n, v in full.items() if n != name})
        assert not isinstance(partial, NonlinearElasticModel), name
        if name in members(ElasticModel):
            assert not isinstance(partial, ElasticModel), name

    class Other(ForwardModel):
        def solve(self, f, u, what="forward", extra=None, *, more):  # a required keyword
            return 0

        def gather_cells(self, cells):  # another name
            return None

        derivative_apply = None  # not callable

    assert sorted(incompatible(ElasticModel, Other)) == ["derivative_apply", "gather_cells", "solve"]

"""The -taoreg_ option table: typed values, defaults, unknown and unused options."""
import pytest
from petsc4py import PETSc

from taoreg.app.options import AppOptions, help_table
from taoreg.app.table import OPTIONS, PREFIX
from taoreg.errors import InputError
from taoreg.labels import lookup


@pytest.fixture
def db():
    d = PETSc.Options()
    before = set(d.getAll())
    yield d
    for k in set(d.getAll()) - before:
        d.delValue(k)


def test_defaults_and_typed_values(db):
    o = AppOptions(OPTIONS, PREFIX, db)
    assert o["E0"] == {None: 10.0} and o["fixed_labels"] == () and o["fix_outer_boundary"] is False
    db.setValue("taoreg_E0", "12, 3:30 ,4:1e2")
    db.setValue("taoreg_fixed_labels", "5,6")
    db.setValue("taoreg_fix_outer_boundary", None)
    db.setValue("taoreg_label_names", "1:prostate,2:bladder")
    assert o["E0"] == {None: 12.0, 3: 30.0, 4: 100.0}
    assert o["fixed_labels"] == (5, 6) and o["fix_outer_boundary"] is True
    assert o["label_names"] == {1: "prostate", 2: "bladder"}
    assert lookup(o["E0"], 4, "E0") == 100.0 and lookup(o["E0"], 9, "E0") == 12.0


@pytest.mark.parametrize("name, value, message", [
    ("E0", "1,2", "two default values"),
    ("E0", "inf", "not a finite number"),
    ("fixed_labels", "5,x", "'x' is not an integer"),
    ("fix_outer_boundary", "maybe", "not true or false"),
    ("label_names", "prostate", "is not LABEL:NAME"),
    ("mode", "inverse", "is not one of"),
])
def test_malformed_values_name_the_option(db, name, value, message):
    db.setValue("taoreg_" + name, value)
    with pytest.raises(InputError, match=message) as e:
        AppOptions(OPTIONS, PREFIX, db)[name]
    assert f"-taoreg_{name}" in str(e.value)


def test_unknown_option_suggests_the_closest(db):
    db.setValue("taoreg_fixed_label", "5")
    with pytest.raises(InputError, match="did you mean -taoreg_fixed_labels"):
        AppOptions(OPTIONS, PREFIX, db).check_known()


def test_given_but_unread_option_is_an_error(db):
    db.setValue("taoreg_pressure", "2:1")
    o = AppOptions(OPTIONS, PREFIX, db)
    o.check_known()
    o["moving_mesh"]
    with pytest.raises(InputError, match="-taoreg_pressure was given but is not used"):
        o.check_used()
    o["pressure"]
    o.check_used()


def test_help_table_has_every_option_with_default_and_help():
    text = help_table(OPTIONS, PREFIX)
    for opt in OPTIONS.values():
        assert "-taoreg_" + opt.name in text
        assert opt.help and opt.help in text


@pytest.mark.mpi
def test_unread_options_are_judged_alike_on_every_rank(db):
    """Rank 0 alone reads the input options: one read there counts on every rank (otherwise
    the other ranks would stop with an error while rank 0 goes on, and the run would hang)."""
    db.setValue("taoreg_pressure", "2:1")
    db.setValue("taoreg_margin", "5")
    o = AppOptions(OPTIONS, PREFIX, db)
    if PETSc.COMM_WORLD.getRank() == 0:
        o["pressure"]
    with pytest.raises(InputError, match="-taoreg_margin was given but is not used") as e:
        o.check_used()  # collective: raises on every rank
    assert e.value.collective
    o["margin"]
    o.check_used()


def test_defaults_are_the_settings_defaults(db):
    """One source of defaults: with no option given, the settings read from the options are
    the library's own defaults (the drift this replaced: rms_tol 1e-3 as an option, 0 in the
    optimizer)."""
    from taoreg.fem.forward import ModelSettings
    from taoreg.inverse.optimizer import OptimizerSettings
    from taoreg.inverse.settings import RegistrationSettings
    from taoreg.mesh.labels import MeshingSettings

    o = AppOptions(OPTIONS, PREFIX, db)
    assert o.settings(RegistrationSettings) == RegistrationSettings()
    assert o.settings(MeshingSettings) == MeshingSettings()
    assert o.settings(ModelSettings) == ModelSettings()
    assert OPTIONS["rms_tol"].default == OptimizerSettings().rms_tol == 1e-3
    assert OPTIONS["mesh_size"].default == MeshingSettings().size_mm
    db.setValue("taoreg_alternate_cycles", "7")
    db.setValue("taoreg_fixed_labels", "5")
    db.setValue("taoreg_mesh_size", "3")
    s = o.settings(RegistrationSettings)
    assert s.optimizer.alternate_cycles == 7 and s.model.fixed_labels == (5,)
    assert o.settings(MeshingSettings).size_mm == 3.0


def test_parameter_names_are_shown_as_options():
    from taoreg.errors import InputError as Error

    o = AppOptions(OPTIONS, PREFIX, PETSc.Options())
    assert o.render("`size_mm` must be a positive number") == "-taoreg_mesh_size must be a positive number"
    assert o.render("`E0`: -1 for label 2") == "-taoreg_E0: -1 for label 2"
    assert o.render("`reference_surfaces` has no surface") == "-taoreg_reference_surfaces has no surface"
    assert o.render("`not_an_option` here") == "not_an_option here"
    e = Error("`margin_mm` must be a non-negative number", collective=True)
    assert str(e) == "margin_mm must be a non-negative number"
    assert o.render(e.marked) == "-taoreg_margin must be a non-negative number"


def test_errors_keep_their_marks_across_ranks():
    """on_root sends rank 0's error to the others: it arrives with its parameter marks."""
    import pickle

    from taoreg.errors import InputError as Error

    e = pickle.loads(pickle.dumps(Error("`E0`: -1 for label 2", collective=True)))
    assert e.marked == "`E0`: -1 for label 2" and str(e) == "E0: -1 for label 2" and e.collective


def test_help_groups_the_options_by_job():
    import re

    in_section = lambda name: {n for n, o in OPTIONS.items() if o.section == name}  # noqa: E731
    assert "images" not in {o.section for o in OPTIONS.values()}  # it mixed meshing, outputs and inputs
    assert {n for n in OPTIONS if n.startswith("mesh_")} | {"margin"} == in_section("meshing")
    assert in_section("outputs") == {"report", "vtu", "outside_mesh", "image_format", "default_value"}
    assert {n for n in OPTIONS if n.startswith("image_") and n != "image_format"} <= in_section("objective")
    assert {"moving_labels", "reference_labels", "moving_image", "landmarks"} <= in_section("inputs")
    assert {"transform", "apply_image", "apply_labels", "apply_landmarks", "interpolator"} <= in_section("apply")
    heads = re.findall(r"^  \[(\w+)\]$", help_table(OPTIONS, PREFIX), re.M)
    assert len(heads) == len(set(heads)) == len({o.section for o in OPTIONS.values()})  # each one block

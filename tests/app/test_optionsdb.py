"""PETSc's options database once PETSc runs (taoreg.app.optionsdb): the values of PETSc's
options checked on a scratch copy, the record of what was read kept."""
import pytest

from taoreg.app.optionsdb import check_petsc_options, options_left
from taoreg.errors import InputError


def test_petsc_option_values_are_checked_on_a_scratch_database(petsc_options):
    """The objects a run makes read the options once on a copy of the database: a value PETSc
    refuses is an InputError naming it, and what the run's database says was read is kept
    (so that an option no object of the run reads is still reported as unused)."""
    petsc_options(elast_ksp_rtol="1e-9", tao_max_it="7", taoreg_E0="abc")
    check_petsc_options("taoreg_")  # the application's own options are not PETSc's to judge
    left = dict(options_left())
    assert left["elast_ksp_rtol"] == "1e-9" and left["tao_max_it"] == "7"
    petsc_options(elast_ksp_rtol="abc")
    with pytest.raises(InputError, match=r"^PETSc refused an option: Input string abc has no numeric value "
                                         r"\(-elast_ksp_rtol abc\)$") as e:
        check_petsc_options("taoreg_")
    assert e.value.collective

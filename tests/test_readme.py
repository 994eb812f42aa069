"""The README is a user's guide that stays true: short enough to read, its commands naming only
options that exist, its links reaching files that exist."""
import os
import re

from tests.helpers.cli import ROOT

README = open(os.path.join(ROOT, "README.md")).read()


def test_the_readme_is_a_guide_not_a_logbook():
    assert README.count("\n") < 550  # results and history live in docs/
    first_screen = README[:README.index("\n## ")]
    for needed in ("make demo", "make test", "-taoreg_moving_labels", "-taoreg_organs", "-taoreg_tissue_label",
                   "-taoreg_fixed_labels", "LPS", "displacement.nii.gz", "-taoreg_mode apply", "TransformParameters.txt"):
        assert needed in first_screen, needed


def test_every_option_the_readme_names_exists():
    from taoreg.app.table import OPTIONS, PREFIX

    named = set(re.findall(r"-taoreg_([a-zA-Z_]+[a-zA-Z])", README))
    assert len(named) > 40
    unknown = sorted(n for n in named if n not in OPTIONS)
    assert not unknown, [f"-{PREFIX}{n}" for n in unknown]


def test_every_relative_link_reaches_a_file():
    links = re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", README)
    assert links
    missing = [link for link in links if not os.path.exists(os.path.join(ROOT, link))]
    assert not missing, missing

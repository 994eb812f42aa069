"""The seed's Table 1 on phantoms with known truth: landmark errors inside the prostate (and
dense errors, Dice, surface distances, folding, run time) for the identity ("rigid": the
bones are aligned), SimpleITK Demons on images whose prostate is replaced by its mean
intensity (as the seed did), SimpleITK B-spline free-form deformation, and taoreg.  Every
method is judged only through its displacement field in ITK's convention.

- cases: the phantom cases, made (or reused) in their folders and loaded;
- score: every metric of one method's field on one case (evaluate);
- baselines: the intensity-based methods (identity, Demons, B-spline);
- taoreg_runs: taoreg's runs, through its command line as a user runs it, and taoreg_pairs'
  leave-one-out runs;
- run: the driver (compare_cases): each case, each method run or reused, scored;
- table: the markdown tables, compare.csv and compare.png;
- tune: the baselines' tuning sweep.

The command line is taoreg.compare.cli (python -m taoreg.compare; its options in cli.py).
"""
from .cases import PROSTATE, case_folder, load_case, make_case
from .run import ALL_METHODS, METHODS, check_request, compare_case, compare_cases, pairs_row, run_method
from .score import ORGANS, evaluate
from .table import seed_table, summary_table, variant_table, write_outputs
from .taoreg_runs import NAMES, PAIRS_METHOD, TAOREG_OPTIONS, TAOREG_RUNS, leave_one_out, run_taoreg, taoreg_extras

__all__ = ["ALL_METHODS", "METHODS", "NAMES", "ORGANS", "PAIRS_METHOD", "PROSTATE", "TAOREG_OPTIONS", "TAOREG_RUNS",
           "case_folder", "check_request", "compare_case", "compare_cases", "evaluate", "leave_one_out", "load_case",
           "make_case", "pairs_row", "run_method", "run_taoreg", "seed_table", "summary_table", "taoreg_extras",
           "variant_table", "write_outputs"]

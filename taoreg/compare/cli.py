"""python -m taoreg.compare -options_file options/compare.opts: the comparison's command line
(the comparison itself: taoreg.compare)."""


def main():
    from ..app.startup import tool_main

    return tool_main("compare", run_compare, compare_options)


def compare_options():
    """The -compare_ options; their defaults are compare_cases'."""
    from ..app.options import Table
    from ..phantom.case import VARIANTS
    from .run import ALL_METHODS, METHODS, compare_cases

    t = Table(intro=["taoreg.compare options (the taoreg runs read -compare_taoreg_options):"])
    s = "compare"
    t.add(s, "output", "path", "folder for the cases, the fields, compare.csv, the table and the plot", "out/compare")
    t.add(s, "seeds", "labels", "phantom seeds: one case (patient) each", sets=(compare_cases, "seeds"))
    t.add(s, "scale", "real", "scale of the phantom anatomy", sets=(compare_cases, "scale"))
    t.add(s, "spacing", "reals", "voxel spacing of the phantom images (mm)", sets=(compare_cases, "spacing"))
    t.add(s, "truth_mesh_size", "real", "element size of the truth simulation (mm)",
          sets=(compare_cases, "truth_mesh_size"))
    t.add(s, "landmarks", "int", "landmarks (calcifications) in each prostate", sets=(compare_cases, "landmarks"))
    t.add(s, "variants", "string", "phantom variants, among " + ", ".join(VARIANTS), ",".join(VARIANTS))
    t.add(s, "methods", "string", "methods to run, among " + ", ".join(ALL_METHODS), ",".join(METHODS))
    t.add(s, "taoreg_options", "path", "options file of the taoreg runs", sets=(compare_cases, "taoreg_options"))
    t.add(s, "reuse", "bool", "reuse cases and fields already in the output folder", sets=(compare_cases, "reuse"))
    t.add(s, "tune", "bool", "run the baselines' tuning sweep (taoreg.compare.tune) on these seeds and "
          "variants instead of the comparison (methods among demons, bspline)", False)
    t.add(s, "quiet", "bool", "print only the table", False)
    return t


def run_compare(comm, opts):
    from .run import compare_cases

    folder, seeds, scale = opts["output"], opts["seeds"], opts["scale"]
    spacing, h, n_marks = opts["spacing"], opts["truth_mesh_size"], opts["landmarks"]
    methods = [m.strip() for m in opts["methods"].split(",") if m.strip()]
    variants = [v.strip() for v in opts["variants"].split(",") if v.strip()]
    taoreg_options, reuse, quiet, tune = opts["taoreg_options"], opts["reuse"], opts["quiet"], opts["tune"]
    opts.check_used()
    log = (lambda s: None) if quiet else (lambda s: print(s, flush=True))
    if tune:
        from .tune import tune_cases

        print(tune_cases(comm, folder, seeds, scale, spacing, h, n_marks, methods, reuse, variants, log), flush=True)
        return
    table = compare_cases(comm, folder, seeds, scale, spacing, h, n_marks, methods, taoreg_options, reuse, variants,
                          log)
    print(table, flush=True)

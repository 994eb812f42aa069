"""python -m taoreg.phantom -options_file options/phantom.opts: the phantom generator's command
line (the case itself: taoreg.phantom.case)."""


def main():
    from ..app.startup import tool_main

    return tool_main("phantom", run_phantom, phantom_options)


def phantom_options():
    """The -phantom_ options; their defaults are make_phantom's."""
    from ..app.options import Table
    from .case import PRESSURE, TRUE_E, VARIANTS, make_phantom

    t = Table(intro=["taoreg.phantom options (the truth simulation's solver: -elast_*):"])
    s = "phantom"
    t.add(s, "output", "path", "folder for the images, landmarks and truth", "out/phantom")
    t.add(s, "seed", "int", "0: the nominal anatomy; other values vary sizes, positions, stiffness and loads",
          sets=(make_phantom, "seed"))
    t.add(s, "scale", "real", "scale of the anatomy (1: a prostate of about 40 x 30 x 32 mm)",
          sets=(make_phantom, "scale"))
    t.add(s, "spacing", "reals", "voxel spacing of the images (mm), x,y,z", sets=(make_phantom, "spacing"))
    t.add(s, "truth_mesh_size", "real", "element size of the fine mesh of the truth simulation (mm)",
          sets=(make_phantom, "h"))
    t.add(s, "E", "labelmap", "Young's modulus (kPa) of the truth, default and LABEL:VALUE (1 tissue, "
          "2 prostate, 3 bladder, 4 rectum, 5 bone)", dict(TRUE_E))
    t.add(s, "poisson", "real", "Poisson ratio of the truth", default_text="the variant's",
          sets=(make_phantom, "poisson"))
    t.add(s, "variant", "choice", "how the case departs from the model a registration fits: " + ", ".join(VARIANTS),
          choices=tuple(VARIANTS), sets=(make_phantom, "variant"))
    t.add(s, "pressure", "labelmap", "pressure (kPa) on the bladder and rectum walls", dict(PRESSURE))
    t.add(s, "landmarks", "int", "number of calcifications (landmarks) in the prostate",
          sets=(make_phantom, "n_landmarks"))
    t.add(s, "bladder_radius", "real", "radius (mm) of the bladder, which stays on the prostate (a full bladder: "
          "the large organ of a clinical-size case)", default_text="the anatomy's",
          sets=(make_phantom, "bladder_radius"))
    t.add(s, "noise", "real", "standard deviation of the image noise (HU)", sets=(make_phantom, "noise"))
    t.add(s, "quiet", "bool", "print nothing but errors", False)
    return t


def run_phantom(comm, opts):
    from ..parallel import print0
    from .case import make_phantom

    folder, seed, scale = opts["output"], opts["seed"], opts["scale"]
    spacing, h = opts["spacing"], opts["truth_mesh_size"]
    E, nu, pressure = opts["E"], opts["poisson"], opts["pressure"]
    n_landmarks, noise, quiet = opts["landmarks"], opts["noise"], opts["quiet"]
    variant, bladder_radius = opts["variant"], opts["bladder_radius"]
    opts.check_used()
    log = (lambda s: None) if quiet else (lambda s: print0(comm, s))
    make_phantom(comm, folder, seed=seed, scale=scale, spacing=spacing, h=h, E=E, poisson=nu,
                 pressure=pressure, n_landmarks=n_landmarks, noise=noise, variant=variant,
                 bladder_radius=bladder_radius, log=log)

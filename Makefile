# taoreg: `make demo` and `make test` set everything up on a fresh Debian 12 machine.
SHELL := /bin/bash

# Debian's petsc4py is found only through PETSC_DIR (its .pth file reads it).
PETSC_DIR ?= /usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real
export PETSC_DIR
# OpenMPI refuses to run as root without these.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
# CI machines have 2 cores and no accelerators: quiet OpenMPI's probing.
export OMPI_MCA_btl_vader_single_copy_mechanism := none

VENV    := .venv
PY      := $(VENV)/bin/python
MPIRUN  := mpirun --oversubscribe -n 2
PYTEST  := $(PY) -m pytest -q -p no:cacheprovider
# The serial suite runs in this many pytest workers, a test file per worker at a time so that
# its module fixtures are made once.  Three on the CI machines' 2 cores: many tests wait on a
# child taoreg or mpirun starting up, and the suite took 248 s in 3 workers against 259 s in 2
# (one BLAS thread each, the same machine, one after the other).
TEST_WORKERS ?= 3

DEB_PACKAGES := python3-petsc4py python3-mpi4py openmpi-bin python3-numpy python3-scipy \
  python3-h5py python3-meshio python3-matplotlib python3-pytest python3-skimage \
  python3-pygalmesh python3-venv libglu1-mesa libxrender1 libxcursor1 libxft2 libxinerama1

.PHONY: setup demo test test-serial test-mpi bench clean distclean

setup: $(VENV)/.taoreg-setup

# Idempotent: Debian packages only if missing, the venv only if setup.cfg changed.
$(VENV)/.taoreg-setup: setup.cfg pyproject.toml
	@missing=$$(for p in $(DEB_PACKAGES); do \
	    dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" != 0 ]; then echo "taoreg: missing Debian packages (run as root or sudo apt-get install):" $$missing; exit 1; fi; \
	  echo "installing Debian packages:" $$missing; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  apt-get update -qq && apt-get install -y -qq --no-install-recommends $$missing >/dev/null; \
	fi
	[ -x $(PY) ] || /usr/bin/python3 -m venv --system-site-packages $(VENV)
	@# pip must not replace the system numpy/scipy that petsc4py, scipy and h5py were built against.
	/usr/bin/python3 -c 'import numpy, scipy; print(f"numpy=={numpy.__version__}\nscipy=={scipy.__version__}")' > $(VENV)/constraints.txt
	@# The venv finds petsc4py by itself, also when run without this Makefile.
	echo "import os; os.environ.setdefault('PETSC_DIR', '$(PETSC_DIR)')" > \
	  $$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/00-taoreg-petsc-dir.pth
	$(PY) -m pip install -q --disable-pip-version-check -c $(VENV)/constraints.txt -e '.[test]'
	touch $@

# The whole chain on the phantom: images with known truth, then the registration.
demo: setup
	$(PY) -m taoreg.phantom -options_file options/phantom.opts
	$(PY) -m taoreg -options_file options/demo.opts

# The whole suite (in TEST_WORKERS processes), then the tests marked `mpi` on 2 ranks; fails if
# either fails.
test: test-serial test-mpi

# One BLAS thread per process: each pytest worker, and each rank of the mpi run, has a core of
# its own, and OpenBLAS's threads on the other's core only wait for it (the suite's system
# time fell from 52 s to 14 s on its two heaviest files).
test-serial test-mpi: export OPENBLAS_NUM_THREADS := 1
test-serial test-mpi: export OMP_NUM_THREADS := 1

test-serial: setup
	$(PYTEST) -n $(TEST_WORKERS) --dist loadfile tests

test-mpi: setup
	$(MPIRUN) $(PYTEST) --color=no -m mpi tests

bench: setup
	$(PY) -m taoreg.bench

clean:
	rm -rf out .pytest_cache
	find . -name __pycache__ -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV) taoreg.egg-info

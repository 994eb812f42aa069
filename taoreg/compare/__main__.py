"""python -m taoreg.compare -options_file options/compare.opts (see taoreg/compare/__init__.py)."""
import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())

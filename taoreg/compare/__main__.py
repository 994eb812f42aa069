"""python -m taoreg.compare -options_file options/compare.opts (see taoreg/compare/cli.py)."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())

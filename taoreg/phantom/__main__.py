"""python -m taoreg.phantom -options_file options/phantom.opts (see taoreg/phantom/cli.py)."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())

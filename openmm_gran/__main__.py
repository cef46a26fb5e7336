"""``python -m openmm_gran ...`` is the ``gran`` command line."""

import sys

from openmm_gran.cli.main import main

if __name__ == "__main__":
    sys.exit(main())

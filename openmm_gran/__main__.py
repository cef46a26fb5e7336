"""``python -m openmm_gran ...`` is the ``gran`` command line."""

from __future__ import annotations

import sys

from openmm_gran.cli.gran import main

if __name__ == "__main__":
    sys.exit(main())

"""A step for tests/test_reproductions.py: ``python -m tests.test_reproductions_helper OUT
TEXT`` writes TEXT to OUT and, like the protocols, refuses to replace an existing OUT."""

import sys
from pathlib import Path

if __name__ == "__main__":
    out = Path(sys.argv[1])
    if out.exists():
        print(f"error: {out}: file exists", file=sys.stderr)
        sys.exit(2)
    out.write_text(sys.argv[2])

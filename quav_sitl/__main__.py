"""`python -m quav_sitl` is `quav plant`."""

import sys

from quav_sitl.tools.cli import main

if __name__ == "__main__":
    sys.exit(main(["plant", *sys.argv[1:]], process=True))

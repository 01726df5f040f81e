"""`python -m firmware_bridge` is `quav controller`."""

import sys

from quav_sitl.tools.cli import main

if __name__ == "__main__":
    sys.exit(main(["controller", *sys.argv[1:]], process=True))

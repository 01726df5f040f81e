"""`python -m predictor_service` is `quav predictor`."""

import sys

from quav_sitl.tools.cli import main

if __name__ == "__main__":
    sys.exit(main(["predictor", *sys.argv[1:]], process=True))

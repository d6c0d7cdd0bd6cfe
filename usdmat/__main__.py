import sys

from usdmat.cli import main

# The guard matters: `usdmat train` renders its data bank in a spawn process pool, whose workers import this
# module again; without it each worker would start the CLI over.
if __name__ == "__main__":
    sys.exit(main())

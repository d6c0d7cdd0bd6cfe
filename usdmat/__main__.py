import sys

from usdmat.cli import main

sys.exit(main())

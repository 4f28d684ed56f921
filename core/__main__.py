import sys

from barrierless.cli import main

sys.exit(main())

import sys

from barrierless.apps.cli import main

sys.exit(main())

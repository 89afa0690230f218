"""`python -m lensmotion`: the same as the `lensmotion` command."""

import sys

from lensmotion.cli import main

sys.exit(main())

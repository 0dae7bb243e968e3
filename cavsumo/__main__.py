"""`python -m cavsumo` is the `cavsumo` command."""

import sys

from cavsumo.cli import main

sys.exit(main())

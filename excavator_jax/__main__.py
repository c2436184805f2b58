"""``python -m excavator_jax``: the command line."""

import sys

from excavator_jax.apps.cli import main

sys.exit(main())

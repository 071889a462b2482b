"""``python -m ninb``: the same as the ``ninb`` command."""

import sys

from .cli import main

sys.exit(main())

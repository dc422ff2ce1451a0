"""``python -m palpsim.cli``: the same as the ``palpsim`` command."""

import sys

from . import main

sys.exit(main())

"""``python -m cosim.cli``: the ``waterflood`` command line."""

import sys

from . import main

sys.exit(main())

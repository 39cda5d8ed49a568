"""``python -m hil.cli``: the ``ftfosmc`` command."""

import sys

from hil.cli import main

sys.exit(main())

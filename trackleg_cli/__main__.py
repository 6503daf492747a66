"""``python -m trackleg_cli`` is the ``trackleg`` command."""

import sys

from . import main

sys.exit(main())

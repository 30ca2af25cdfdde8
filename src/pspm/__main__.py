"""``python -m pspm``: the same as the ``pspm`` command."""
import sys

from pspm.cli import main

sys.exit(main())

"""``python -m mirefine``: the same as the ``mirefine`` command."""
import sys

from mirefine.cli import main

sys.exit(main())

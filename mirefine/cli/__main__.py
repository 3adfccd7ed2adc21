"""``python -m mirefine.cli``: the same as the ``mirefine`` command."""
import sys

from mirefine.cli import main

sys.exit(main())

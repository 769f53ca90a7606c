"""``python -m discrl.cli``: the ``discrl`` command."""

import sys

from discrl.cli.main import main

sys.exit(main())

"""``python -m virtual_hw``: the ``virtual-hw`` command (see ``virtual_hw.cli``)."""

import sys

from virtual_hw.cli import main

sys.exit(main())

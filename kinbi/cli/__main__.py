"""``python -m kinbi.cli ...`` (and ``torchrun -m kinbi.cli train ...``): the ``kinbi`` command."""

import sys

from kinbi.cli import main

sys.exit(main())

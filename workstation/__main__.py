"""``python -m workstation ...`` is the ``workstation`` command."""

import sys

from workstation.app.cli import main

sys.exit(main())

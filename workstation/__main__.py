"""``python -m workstation ...`` is the ``workstation`` command."""

import sys

from workstation.app import main

sys.exit(main())

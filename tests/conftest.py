"""Make the tests import the ``workstation`` package of *this* checkout.

The environment has ``sdm-workstation`` installed in editable mode from another checkout; a
plain ``pytest`` run (which does not put the repository root on ``sys.path``) would otherwise
test that copy instead of this one.
"""

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

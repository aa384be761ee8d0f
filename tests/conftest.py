"""Suite-wide settings.

The library compiles its hot kernels with ``torch.compile`` on first use (:mod:`mtpgo.models.compiled`),
which takes about a minute per kernel on a cold cache. The suite runs the eager path, which computes
the same formulas; tests/models/test_compiled.py compares the two (slow) and sets the switch itself.
"""

from __future__ import annotations

import os

from mtpgo.models.compiled import COMPILE_ENV

os.environ.setdefault(COMPILE_ENV, "0")

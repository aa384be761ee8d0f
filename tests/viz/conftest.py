"""The viewer tests share ``tests/_store.py`` (tiny real model stores, a real uvicorn server)."""

from __future__ import annotations

import sys
from pathlib import Path

TESTS = str(Path(__file__).resolve().parents[1])
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)

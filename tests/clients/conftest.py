"""The client tests share ``tests/_store.py`` (tiny real model stores, real uvicorn servers)."""

from __future__ import annotations

import sys
from pathlib import Path

TESTS = str(Path(__file__).resolve().parents[1])
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)

"""Defaults of the client: timeouts and the retry policy, in one place."""

from __future__ import annotations

from typing import Final

import httpx

__all__ = [
    "BASE_URL_ENV",
    "DEFAULT_BASE_URL",
    "DEFAULT_MAX_RETRIES",
    "DEFAULT_TIMEOUT",
    "INITIAL_RETRY_DELAY",
    "MAX_RETRY_AFTER",
    "MAX_RETRY_DELAY",
    "RETRY_JITTER",
]

BASE_URL_ENV: Final[str] = "MTPGO_BASE_URL"
DEFAULT_BASE_URL: Final[str] = "http://127.0.0.1:8000"

# total 30 s per attempt, 5 s to connect (a prediction takes milliseconds; a batch queue a few more)
DEFAULT_TIMEOUT: Final[httpx.Timeout] = httpx.Timeout(timeout=30.0, connect=5.0)
DEFAULT_MAX_RETRIES: Final[int] = 2

# backoff before retry n (0-based): min(INITIAL_RETRY_DELAY * 2**n, MAX_RETRY_DELAY) * (1 - RETRY_JITTER * u),
# u ~ U[0, 1); a server's Retry-After of at most MAX_RETRY_AFTER seconds is honoured instead.
INITIAL_RETRY_DELAY: Final[float] = 0.5
MAX_RETRY_DELAY: Final[float] = 8.0
RETRY_JITTER: Final[float] = 0.25
MAX_RETRY_AFTER: Final[float] = 60.0

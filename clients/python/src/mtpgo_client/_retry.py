r"""The retry policy: which answers are retried and how long to wait before the next attempt.

The wait before retry ``n`` (0-based) is the server's ``Retry-After`` when it sends one of at most
:data:`~mtpgo_client._constants.MAX_RETRY_AFTER` seconds, otherwise an exponential backoff with jitter:

.. math::

    d_n = \min(d_0 \, 2^n, d_{max}) \, (1 - j u), \qquad u \sim U[0, 1)

with :math:`d_0` = ``INITIAL_RETRY_DELAY``, :math:`d_{max}` = ``MAX_RETRY_DELAY`` and :math:`j` =
``RETRY_JITTER``.
"""

from __future__ import annotations

import email.utils
import random
import time
from collections.abc import Callable, Mapping

from mtpgo_client._constants import INITIAL_RETRY_DELAY, MAX_RETRY_AFTER, MAX_RETRY_DELAY, RETRY_JITTER

__all__ = ["parse_retry_after", "retry_delay", "should_retry_status"]


def should_retry_status(status: int) -> bool:
    """Whether an answer with this HTTP status is worth another attempt: 429 and every 5xx."""
    return status == 429 or 500 <= status <= 599


def parse_retry_after(headers: Mapping[str, str], now: Callable[[], float] = time.time) -> float | None:
    """The wait [s] a server asks for: ``retry-after-ms``, else ``Retry-After`` (seconds or HTTP date).

    Returns ``None`` when neither header is present or parses; negative waits count as zero.
    """
    lowered = {k.lower(): v for k, v in headers.items()}
    if "retry-after-ms" in lowered:
        try:
            return max(float(lowered["retry-after-ms"]) / 1000.0, 0.0)
        except ValueError:
            pass
    value = lowered.get("retry-after")
    if value is None:
        return None
    try:
        return max(float(value), 0.0)
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(when.timestamp() - now(), 0.0)


def retry_delay(
    attempt: int, headers: Mapping[str, str] | None = None, rand: Callable[[], float] = random.random
) -> float:
    """Seconds to wait before retry number ``attempt`` (0-based) after an answer with ``headers``.

    Args:
        attempt: how many retries came before this one.
        headers: the failed answer's headers (``None`` after a connection error or timeout).
        rand: source of the jitter, uniform on [0, 1).
    """
    if headers is not None:
        asked = parse_retry_after(headers)
        if asked is not None and asked <= MAX_RETRY_AFTER:
            return asked
    backoff = min(INITIAL_RETRY_DELAY * 2.0**attempt, MAX_RETRY_DELAY)
    return backoff * (1.0 - RETRY_JITTER * rand())

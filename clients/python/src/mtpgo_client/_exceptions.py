"""The client's exceptions: one tree, keyed by HTTP status in :func:`make_status_error`.

::

    MtpgoError
    └── APIError                       .message .request .body
        ├── APIConnectionError         no answer (refused, reset, DNS)
        │   └── APITimeoutError        no answer within the timeout
        ├── APIResponseValidationError an answer that does not match the schema
        └── APIStatusError             a 4xx/5xx answer: .response .status_code .code .errors .retry_after
            ├── BadRequestError            400
            ├── NotFoundError              404 (unknown model id)
            ├── RequestTooLargeError       413 (body, scenes, agents or history over the limits)
            ├── UnprocessableEntityError   422 (.path: JSON path of the offending field)
            ├── RateLimitError             429
            ├── ServiceUnavailableError    503 (queue full or no model; .retry_after)
            └── InternalServerError        every other 5xx (500 inference failed, 504 deadline)
"""

from __future__ import annotations

from typing import Any

import httpx
from pydantic import ValidationError

from mtpgo_client._retry import parse_retry_after
from mtpgo_client.types.service import ErrorDetail, ErrorResponse

__all__ = [
    "APIConnectionError",
    "APIError",
    "APIResponseValidationError",
    "APIStatusError",
    "APITimeoutError",
    "BadRequestError",
    "InternalServerError",
    "MtpgoError",
    "NotFoundError",
    "RateLimitError",
    "RequestTooLargeError",
    "ServiceUnavailableError",
    "UnprocessableEntityError",
    "make_status_error",
]


class MtpgoError(Exception):
    """Base of every exception the client raises."""


class APIError(MtpgoError):
    """A request to the service failed.

    Attributes:
        message: what went wrong.
        request: the request that failed.
        body: the decoded JSON body of the answer, or its text, or ``None`` without an answer.
    """

    def __init__(self, message: str, request: httpx.Request, *, body: object | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.request = request
        self.body = body


class APIConnectionError(APIError):
    """The service could not be reached, or the connection broke before an answer."""

    def __init__(self, request: httpx.Request, message: str = "Connection error.") -> None:
        super().__init__(message, request)


class APITimeoutError(APIConnectionError):
    """No answer within the timeout."""

    def __init__(self, request: httpx.Request, message: str = "Request timed out.") -> None:
        super().__init__(request, message)


class APIResponseValidationError(APIError):
    """The service answered with a body that does not match the expected schema."""

    def __init__(self, response: httpx.Response, body: object, reason: str) -> None:
        super().__init__(f"unexpected response body: {reason}", response.request, body=body)
        self.response = response
        self.status_code = response.status_code


class APIStatusError(APIError):
    """The service answered with a 4xx or 5xx status.

    Attributes:
        response: the answer.
        status_code: its HTTP status.
        code: the service's error code (``validation_error``, ``model_not_found``, ``queue_full``, ...),
            or ``None`` when the body is not an error body.
        errors: the per-field problems the service reported.
        retry_after: seconds the service asked to wait (``Retry-After``), or ``None``.
    """

    def __init__(self, message: str, *, response: httpx.Response, body: object | None) -> None:
        super().__init__(message, response.request, body=body)
        self.response = response
        self.status_code = response.status_code
        self.retry_after = parse_retry_after(response.headers)
        try:
            error = ErrorResponse.model_validate(body)
        except ValidationError:
            self.code: str | None = None
            self.errors: list[ErrorDetail] = []
        else:
            self.code = error.code
            self.errors = error.errors


class BadRequestError(APIStatusError):
    """400: the request could not be read."""


class NotFoundError(APIStatusError):
    """404: no such model (or path)."""


class RequestTooLargeError(APIStatusError):
    """413: the body, or a scene in it, is over the service's limits."""


class UnprocessableEntityError(APIStatusError):
    """422: invalid input; :attr:`path` is the JSON path of the (first) offending field."""

    @property
    def path(self) -> str | None:
        """JSON path of the first offending field, e.g. ``scenes[0].agents[1].history[3].t``."""
        return self.errors[0].path if self.errors else None

    @property
    def paths(self) -> list[str]:
        """JSON paths of every offending field."""
        return [e.path for e in self.errors]


class RateLimitError(APIStatusError):
    """429: too many requests."""


class ServiceUnavailableError(APIStatusError):
    """503: the model's queue is full (retry after :attr:`retry_after` s) or no model can serve."""


class InternalServerError(APIStatusError):
    """A 5xx other than 503: the batch failed (500) or the request passed its deadline (504)."""


def _decode(response: httpx.Response) -> Any:
    try:
        return response.json()
    except ValueError:
        return response.text or None


def make_status_error(response: httpx.Response) -> APIStatusError:
    """The exception for an error answer: one class per status, the base class for the rest."""
    body = _decode(response)
    detail = body.get("message") if isinstance(body, dict) else body
    message = f"Error code: {response.status_code} - {detail}"
    status = response.status_code
    if status == 400:
        return BadRequestError(message, response=response, body=body)
    if status == 404:
        return NotFoundError(message, response=response, body=body)
    if status == 413:
        return RequestTooLargeError(message, response=response, body=body)
    if status == 422:
        return UnprocessableEntityError(message, response=response, body=body)
    if status == 429:
        return RateLimitError(message, response=response, body=body)
    if status == 503:
        return ServiceUnavailableError(message, response=response, body=body)
    if status >= 500:
        return InternalServerError(message, response=response, body=body)
    return APIStatusError(message, response=response, body=body)

"""``POST /predict``: the route races the prediction against the client's disconnect."""

from __future__ import annotations

import asyncio
import contextlib
import time

from fastapi import APIRouter, Request, Response

from mtpgo.service.answer import run_predict
from mtpgo.service.deps import RegistryDep, SettingsDep
from mtpgo.service.middleware import ARRIVED_KEY
from mtpgo.service.schemas import ErrorResponse, PredictRequest, PredictResponse, Timing

__all__ = ["CLIENT_CLOSED", "router"]

router = APIRouter(tags=["prediction"])
CLIENT_CLOSED = 499  # nginx's status for a client that closed the connection before the answer

_ERRORS = {
    400: "The body could not be read as JSON text (invalid bytes or encoding).",
    404: "Unknown model id.",
    413: "Body, scene count, agents per scene or history length over the limits.",
    422: "Invalid input; `errors` holds the JSON path of every offending field.",
    500: "The batch this request ran in failed (logged).",
    503: "Queue full (with `Retry-After`) or no model loaded for the scene's road type.",
    504: "The request waited past its deadline.",
}


async def _disconnected(request: Request) -> None:
    """Return once the client has gone (the body has been read, so only disconnect messages remain)."""
    while (await request.receive())["type"] != "http.disconnect":
        pass


def server_timing(t: Timing) -> str:
    """The ``Server-Timing`` header of a prediction."""
    return (
        f"queue;dur={t.queue_ms:.3f}, inference;dur={t.inference_ms:.3f}, total;dur={t.total_ms:.3f}, "
        f'batch;desc="{t.batch_size} agents in {t.batch_scenes} scenes"'
    )


@router.post(
    "/predict",
    response_model=PredictResponse,
    summary="Predict the future of every agent of one or more scenes",
    responses={code: {"model": ErrorResponse, "description": text} for code, text in _ERRORS.items()},
)
async def predict(
    body: PredictRequest, request: Request, registry: RegistryDep, settings: SettingsDep
) -> Response:
    """Gaussian-mixture predictions of every agent's next 5 s, in the client's frame and time base.

    Concurrent requests for the same model are merged into one graph batch; the body and the
    ``Server-Timing`` header report queue, inference and total time and the batch size.
    """
    # The body is a PredictResponse (the documented response_model), encoded here from plain data
    # and numpy arrays (run_predict's Answer) rather than validated and serialised by FastAPI.
    arrived = request.scope.get(ARRIVED_KEY, time.perf_counter())
    work = asyncio.ensure_future(run_predict(body, registry, settings, arrived))
    gone = asyncio.ensure_future(_disconnected(request))
    try:
        await asyncio.wait({work, gone}, return_when=asyncio.FIRST_COMPLETED)
    except BaseException:
        work.cancel()
        raise
    finally:
        gone.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await gone
    if not work.done():  # the client left: stop waiting, its queued work is dropped unrun
        work.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await work
        return Response(status_code=CLIENT_CLOSED)
    result = work.result()
    headers = {"Server-Timing": server_timing(result.timing)}
    return Response(result.json(), media_type="application/json", headers=headers)

"""Response body of ``POST /predict``: per agent a Gaussian mixture over the next 25 steps (5 s).

A mirror of the service's wire format, kept identical by the contract test. Unknown fields that a newer
server adds are ignored. :class:`AgentPrediction` turns its mixture into numpy arrays (needs the
``numpy`` extra)::

    agent = response.scenes[0].agent(7)
    agent.weights()      # (M,)          mixture weights, sum 1
    agent.means()        # (M, 25, 2)    mean positions [m], client's frame
    agent.covariances()  # (M, 25, 2, 2) position covariances [m^2]
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, Field

from mtpgo_client._numpy import numpy
from mtpgo_client.types.scene import AgentId

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

__all__ = ["AgentPrediction", "Backend", "Component", "PredictResponse", "ScenePrediction", "Timing"]

Backend = Literal["onnx", "torch"]


class Timing(BaseModel):
    """Where the time went, in milliseconds (also sent as the ``Server-Timing`` header)."""

    queue_ms: float = Field(description="Time waiting for the model's inference thread.")
    inference_ms: float = Field(description="Time of the graph batch this work ran in.")
    total_ms: float = Field(description="Wall time from request arrival to response.")
    batch_size: int = Field(description="Agents in the graph batch (requests merged by the batcher).")
    batch_scenes: int = Field(description="Scenes in the graph batch.")


class Component(BaseModel):
    """One Gaussian component of an agent's predicted mixture."""

    weight: float = Field(ge=-1e10, le=1e10, description="Mixture weight (constant over the horizon).")
    means: list[list[float]] = Field(description="Mean positions [m], 25 x [x, y], client's frame.")
    covariances: list[list[list[float]]] | None = Field(
        default=None, description="Position covariances [m^2], 25 x 2 x 2 (null when not requested)."
    )


class AgentPrediction(BaseModel):
    """The predicted mixture of one agent, components by decreasing weight."""

    id: AgentId
    components: list[Component] = Field(description="Mixture components, largest weight first.")

    def weights(self) -> NDArray[np.float64]:
        """Mixture weights, shape ``(M,)``."""
        weights: NDArray[np.float64] = numpy().asarray([c.weight for c in self.components], dtype=float)
        return weights

    def means(self) -> NDArray[np.float64]:
        """Mean positions [m] in the client's frame, shape ``(M, 25, 2)``."""
        means: NDArray[np.float64] = numpy().asarray([c.means for c in self.components], dtype=float)
        return means

    def covariances(self) -> NDArray[np.float64]:
        """Position covariances [m^2] in the client's frame, shape ``(M, 25, 2, 2)``.

        Raises:
            ValueError: the request asked for no covariances (``covariances=False``).
        """
        covs = [c.covariances for c in self.components]
        if any(c is None for c in covs):
            raise ValueError(f"agent {self.id!r}: the response carries no covariances (covariances=False)")
        out: NDArray[np.float64] = numpy().asarray(covs, dtype=float)
        return out


class ScenePrediction(BaseModel):
    """Predictions for one scene."""

    id: str | None = Field(default=None, description="The scene id the client sent.")
    model: str = Field(description="Id of the model that produced the prediction.")
    backend: Backend = Field(description="Runtime that executed it.")
    t0: float = Field(description="Prediction time [s], client's time base.")
    timestamps: list[float] = Field(description="Time [s] of each of the 25 future steps, client's base.")
    agents: list[AgentPrediction] = Field(description="One entry per returned agent, in request order.")
    calibrated: bool = Field(default=False, description="Whether a fitted calibration was applied.")
    estimated: list[str] = Field(
        default_factory=list,
        description="Road geometry the model needed that the scene did not give, estimated from the "
        "agents' histories instead (`ring`: the roundabout's inner and outer radius).",
    )
    timing: Timing

    def agent(self, agent_id: int | str) -> AgentPrediction:
        """The prediction of the agent with this id.

        Raises:
            KeyError: no returned agent has this id (the message lists the returned ids).
        """
        for agent in self.agents:
            if agent.id == agent_id:
                return agent
        raise KeyError(f"no agent {agent_id!r} in scene {self.id!r}; returned: {[a.id for a in self.agents]}")


class PredictResponse(BaseModel):
    """Body of a successful ``POST /predict``."""

    scenes: list[ScenePrediction] = Field(description="One entry per requested scene, in request order.")
    timing: Timing = Field(description="Request timing: max queue and inference over its scenes.")

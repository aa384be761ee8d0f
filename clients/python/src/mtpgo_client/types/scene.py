"""Request bodies of ``POST /predict``: scenes of agent histories plus the road context.

A mirror of the service's wire format (``mtpgo.service.schemas``), kept identical by the contract test
``tests/clients/test_contract.py``. Units are SI (m, s, m/s, m/s^2, rad); positions are vehicle centres
in the client's own planar frame; times in the client's own time base. The prediction time ``t0`` of a
scene is the last time stamp of its histories, and future step ``k`` (0-based) is at ``t0 + (k+1) 0.2`` s.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "AgentClass",
    "AgentId",
    "AgentInput",
    "HighwayRoad",
    "PredictOptions",
    "PredictRequest",
    "RoadContext",
    "RoundaboutRoad",
    "SceneInput",
    "State",
]

ID_INT_RANGE = (-(2**53 - 1), 2**53 - 1)  # the server's range of integer ids
AgentId = Annotated[
    Annotated[int, Field(ge=ID_INT_RANGE[0], le=ID_INT_RANGE[1])]
    | Annotated[str, Field(min_length=1, max_length=200)],
    Field(
        description="Client's agent id (an integer within +-(2^53 - 1) or a non-empty string), echoed back."
    ),
]
Coordinate = Annotated[float, Field(ge=-1e6, le=1e6)]
AgentClass = Literal["car", "van", "truck", "bus", "trailer", "motorcycle", "bicycle", "pedestrian"]


class _Request(BaseModel):
    """Base of every request model: finite floats only, unknown fields rejected (as the service does)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class State(_Request):
    """One observed state of an agent; omitted velocities, accelerations and heading are estimated."""

    t: float = Field(ge=-1e10, le=1e10, description="Time stamp [s]; strictly increasing, uniform.")
    x: float = Field(ge=-1e6, le=1e6, description="Position x [m] of the vehicle centre.")
    y: float = Field(ge=-1e6, le=1e6, description="Position y [m] of the vehicle centre.")
    vx: float | None = Field(default=None, ge=-1e3, le=1e3, description="Velocity x [m/s].")
    vy: float | None = Field(default=None, ge=-1e3, le=1e3, description="Velocity y [m/s].")
    ax: float | None = Field(default=None, ge=-1e3, le=1e3, description="Acceleration x [m/s^2].")
    ay: float | None = Field(default=None, ge=-1e3, le=1e3, description="Acceleration y [m/s^2].")
    heading: float | None = Field(
        default=None, ge=-1e3, le=1e3, description="Yaw [rad], atan2(dy, dx) of the nose."
    )


class AgentInput(_Request):
    """One agent of a scene with its recent history (``class`` on the wire, ``agent_class`` here)."""

    model_config = ConfigDict(populate_by_name=True)

    id: AgentId
    agent_class: AgentClass = Field(default="car", alias="class", description="Road-user class.")
    length: float = Field(gt=0.0, le=50.0, description="Vehicle length [m].")
    width: float = Field(gt=0.0, le=10.0, description="Vehicle width [m].")
    history: list[State] = Field(
        min_length=1,
        description="Observed states, oldest first, at 0.2 s or a finer uniform rate (resampled by the "
        "service); the last state is at the scene's prediction time.",
    )


MIN_LANE_WIDTH = 0.5  # narrowest lane the server accepts [m]
MAX_RING_RADIUS = 500.0  # largest roundabout ring the server accepts [m]


class HighwayRoad(_Request):
    """Road context of a highway scene (the highD layout); x runs along the road."""

    type: Literal["highway"] = Field(description="Road type tag.")
    lane_markings: list[Coordinate] = Field(
        min_length=2,
        max_length=32,
        description="y coordinates [m] of every lane marking of the target's carriageway, both edges "
        "included (k + 1 markings for k lanes, any order, at least 0.5 m apart).",
    )
    driving_direction: Literal[1, 2] = Field(
        description="highD driving direction of the target: 1 = toward -x, 2 = toward +x."
    )

    @model_validator(mode="after")
    def _separated_markings(self) -> HighwayRoad:
        ys = sorted(self.lane_markings)
        if not min(b - a for a, b in itertools.pairwise(ys)) >= MIN_LANE_WIDTH:  # the server's check
            raise ValueError(
                f"lane_markings must be at least {MIN_LANE_WIDTH:g} m apart (lanes are the gaps between "
                f"them), got {self.lane_markings}"
            )
        return self


class RoundaboutRoad(_Request):
    """Road context of a roundabout scene (the rounD layout)."""

    type: Literal["roundabout"] = Field(description="Road type tag.")
    centre: tuple[Coordinate, Coordinate] = Field(
        description="Roundabout centre [x, y] in metres, client's frame."
    )
    inner_radius: float | None = Field(
        default=None,
        ge=0.0,
        le=MAX_RING_RADIUS,
        description="Radius [m] of the ring's inner edge (the central island). Models in the `ring` road "
        "context need the ring; without it, it is estimated from the agents that circle the centre and the "
        "scene's prediction lists `ring` under `estimated`.",
    )
    outer_radius: float | None = Field(
        default=None,
        gt=0.0,
        le=MAX_RING_RADIUS,
        description="Radius [m] of the ring's outer edge; given together with `inner_radius`.",
    )

    @model_validator(mode="after")
    def _ring(self) -> RoundaboutRoad:
        if (self.inner_radius is None) != (self.outer_radius is None):
            raise ValueError("inner_radius and outer_radius go together: give both or neither")
        inner, outer = self.inner_radius, self.outer_radius
        if inner is not None and outer is not None and not inner < outer:
            raise ValueError(f"inner_radius ({inner}) must be smaller than outer_radius ({outer})")
        return self


RoadContext = Annotated[
    HighwayRoad | RoundaboutRoad,
    Field(discriminator="type", description="Road context the features need; `type` selects the layout."),
]


class SceneInput(_Request):
    """One traffic scene: every agent's history plus the road context."""

    id: str | None = Field(default=None, max_length=200, description="Client's scene id, echoed back.")
    road: RoadContext
    y_axis: Literal["up", "down"] = Field(
        default="up",
        description="Direction of the y axis of the client's frame: `up` (x east / y north) or `down` "
        "(image frames such as highD's native one).",
    )
    agents: list[AgentInput] = Field(min_length=1, description="Agents of the scene, distinct ids.")
    target: AgentId | None = Field(
        default=None, description="Agent anchoring the model's scene frame (default: the first agent)."
    )
    model: str | None = Field(
        default=None, max_length=200, description="Model id for this scene; overrides the request's `model`."
    )


class PredictOptions(_Request):
    """What to return."""

    agents: list[AgentId] | None = Field(
        default=None, description="Ids of the agents to return (default: every agent of every scene)."
    )
    components: int | None = Field(
        default=None, ge=1, description="Return only the k largest-weight components, renormalised."
    )
    covariances: bool = Field(default=True, description="Include the 2x2 position covariances.")
    decimals: int = Field(default=6, ge=0, le=12, description="Decimal places of every returned number.")
    calibrated: bool = Field(
        default=True, description="Apply the model's post-hoc calibration (false: the raw mixture)."
    )


class PredictRequest(_Request):
    """Body of ``POST /predict``."""

    scenes: list[SceneInput] = Field(min_length=1, description="Scenes to predict.")
    model: str | None = Field(
        default=None,
        max_length=200,
        description="Model id `<dataset>/<motion>-<solver>`; default: the service's per-road default.",
    )
    options: PredictOptions = Field(default_factory=lambda: PredictOptions(), description="Output options.")

    @model_validator(mode="before")
    @classmethod
    def _wrap_single_scene(cls, data: Any) -> Any:
        if isinstance(data, dict) and "agents" in data and "scenes" not in data:
            return {"scenes": [data]}
        return data

"""The base class of the road classes (:mod:`mtpgo.data.features`).

What scene building, the cache, the report and the service ask of a road, whatever its kind.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FloatArray", "RoadBase"]

FloatArray = NDArray[np.float64]
_ROUND = 2  # decimals [m] of the wire form's coordinates


class RoadBase(ABC):
    """What every road class does: the data-set-specific steps of scene building and the service.

    ``wire_type`` is the ``type`` tag of the service's road schema, ``contexts`` the road contexts
    (:data:`mtpgo.scene.ROAD_CONTEXTS`) it computes, the first being the paper's.
    """

    wire_type: ClassVar[str]
    contexts: ClassVar[tuple[str, ...]]

    def check_context(self, context: str | None) -> str:
        """``context`` (``None``: the paper's), or a ValueError naming the ones this road has."""
        if context is None:
            return self.contexts[0]
        if context not in self.contexts:
            raise ValueError(
                f"a {self.wire_type} has the {' or '.join(self.contexts)} context, not {context!r}"
            )
        return context

    @abstractmethod
    def scene_turn(self, origin: tuple[float, float], context: str | None) -> tuple[bool, float]:
        """``(flip, rotation)`` of the scene frame of a target at world ``origin`` (:class:`SceneFrame`)."""
        raise NotImplementedError

    @property
    def fallback_heading(self) -> float:
        """World heading [rad] of an agent that never moves and has no heading of its own."""
        return 0.0

    @abstractmethod
    def features(self, xy: ArrayLike, context: str | None = None) -> FloatArray:
        """The two road features of ``context`` for world positions ``xy`` (..., 2): shape (..., 2)."""
        raise NotImplementedError

    @classmethod
    def lateral_speed(cls, states: NDArray[np.float64]) -> FloatArray:
        """|speed| [m/s] across the direction of travel of world states (..., 7) (the data report)."""
        return np.abs(-states[..., 2] * np.sin(states[..., 6]) + states[..., 3] * np.cos(states[..., 6]))

    def completed(self, context: str, states: NDArray[np.float64]) -> tuple[RoadBase, tuple[str, ...]]:  # noqa: ARG002 (hook)
        """This road completed for ``context``, and the names of what was estimated.

        What ``context`` needs and the road lacks is estimated from world states (N, 7).
        """
        return self, ()

    @abstractmethod
    def to_json(self) -> dict[str, Any]:
        """The road's fields as JSON (the cache manifest's form; the wire form without ``type``)."""
        raise NotImplementedError

    @classmethod
    @abstractmethod
    def from_json(cls, fields: Mapping[str, Any], y_sign: float = 1.0) -> RoadBase:
        """The road from :meth:`to_json`'s fields of a frame whose y axis is ``y_sign`` times world y."""
        raise NotImplementedError

    def wire_json(self) -> dict[str, Any]:
        """The service's wire form (``SceneInput.road``), coordinates rounded to cm."""
        return {"type": self.wire_type} | {k: _rounded(v) for k, v in self.to_json().items()}


def _rounded(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, _ROUND)
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value

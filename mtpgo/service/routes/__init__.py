"""HTTP routes of the service, one small module per concern."""

from mtpgo.service.routes import health, models, predict, viewer

__all__ = ["health", "models", "predict", "viewer"]

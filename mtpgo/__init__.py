"""mtpgo: MTP-GO trajectory prediction with differentially constrained motion models."""

__version__ = "0.1.0"
__all__ = ["__version__"]

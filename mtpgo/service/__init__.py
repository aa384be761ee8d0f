"""The mtpgo prediction service (FastAPI): wire schemas, batching, ONNX Runtime / torch backends."""

__all__: list[str] = []

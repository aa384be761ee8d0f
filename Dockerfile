# The mtpgo prediction service on CPU: `docker build -t mtpgo . && docker run -p 8000:8000 mtpgo`.
# Installs the way the Makefile does (torch pinned first, then the project) and serves the shipped model
# store with the entry point of `make serve`. Build on a machine whose pip index carries the CPU wheel of torch,
# or name an index that does: --build-arg PIP_EXTRA_INDEX_URL=<url> (pip reads it from the environment).
FROM python:3.11-slim

ARG PIP_EXTRA_INDEX_URL=""

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_WAIT_POLICY=PASSIVE \
    MTPGO_MODEL_STORE=/app/models/store \
    MTPGO_CACHE_DIR=/var/cache/mtpgo

WORKDIR /app

# torch first, pinned (as in the Makefile): its own layer, reused while only the project changes
RUN pip install --no-cache-dir torch==2.13.0

COPY pyproject.toml README.md ./
COPY mtpgo ./mtpgo
RUN pip install --no-cache-dir . \
    && groupadd --gid 10001 mtpgo \
    && useradd --no-log-init --create-home --uid 10001 --gid 10001 mtpgo \
    && mkdir -p /var/cache/mtpgo \
    && chown mtpgo:mtpgo /var/cache/mtpgo

# the shipped checkpoints, read-only to the service; exported ONNX graphs go to MTPGO_CACHE_DIR
COPY models/store ./models/store

USER 10001:10001
EXPOSE 8000

# ready only once every model is loaded, exported and warmed up (first boot exports the ONNX graphs)
HEALTHCHECK --interval=15s --timeout=5s --start-period=300s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health/ready', timeout=4)"]

ENTRYPOINT ["mtpgo", "serve"]
CMD ["--host", "0.0.0.0", "--port", "8000"]

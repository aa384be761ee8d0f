# `pre-commit install` once; the hooks then run on every commit (`pre-commit run --all-files` by hand).
# Local hooks: pre-commit installs each from the package index into its own environment, pinned to the
# versions `make lint` uses. mypy and the tests stay in `make test`, too slow for a commit hook.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        entry: ruff check --force-exclude
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        entry: ruff format --force-exclude
        types_or: [python, pyi]
        require_serial: true
      - id: check-added-large-files
        name: no large files
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
        entry: check-added-large-files
        # the shipped checkpoints are ~0.6 MB each; data sets and ONNX caches are far larger
        args: ["--maxkb=1024"]

"""What the service trusts in its model store, and how it checks it.

- Only regular files inside the store are read: a symlink that leads out of it, a FIFO or a device
  named ``*.pt`` is refused without being opened for blocking reads (a FIFO blocked start-up for good).
- A checkpoint is read once into memory, hashed, and loaded from those bytes, so the hash checked is
  the hash of what runs. When the sidecar ``<name>.json`` beside it exists, its ``sha256`` must match,
  its ``id`` must be the checkpoint's, and only then are its metrics trusted (for the default model).
- A checkpoint inside a data-set folder (``round/st-rk4.pt``) must carry the id of its place
  (``round/st-rk4``): a file cannot shadow another model by claiming its id.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from mtpgo.datasets import LiveNames
from mtpgo.scene import DATASETS

__all__ = [
    "MAX_CHECKPOINT_BYTES",
    "MAX_SIDECAR_BYTES",
    "StoreFile",
    "StoreIntegrityError",
    "check_place",
    "read_sidecar",
    "read_store_file",
]

MAX_CHECKPOINT_BYTES: Final[int] = 1 << 30  # the shipped checkpoints are about 0.6 MB each
MAX_SIDECAR_BYTES: Final[int] = 16 << 20
DATASET_FOLDERS: Final[LiveNames] = DATASETS  # the store's data-set folders: one per registered data set


class StoreIntegrityError(ValueError):
    """A store file is not what the service may load (the message names it relative to the store)."""


@dataclass(frozen=True)
class StoreFile:
    """A regular file of the store, read whole."""

    rel: str  # path relative to the store, POSIX form
    data: bytes
    sha256: str


def read_store_file(path: Path, store: Path, max_bytes: int = MAX_CHECKPOINT_BYTES) -> StoreFile:
    """Read a regular file that lies inside ``store`` (after following links).

    Raises:
        StoreIntegrityError: outside the store, not a regular file, too large or unreadable.
    """
    root = store.resolve()
    rel = path.relative_to(store).as_posix() if path.is_relative_to(store) else path.name
    target = path.resolve()
    if not target.is_relative_to(root):
        raise StoreIntegrityError(f"{rel} leads outside the model store (a link?): refused")
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(target, flags)  # O_NONBLOCK: opening a FIFO does not wait for a writer
    except OSError as exc:
        why = "a link loop" if exc.errno == errno.ELOOP else (exc.strerror or type(exc).__name__)
        raise StoreIntegrityError(f"{rel} cannot be opened: {why}") from None
    with os.fdopen(fd, "rb") as f:
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise StoreIntegrityError(f"{rel} is not a regular file (a FIFO, device or folder): refused")
        if info.st_size > max_bytes:
            raise StoreIntegrityError(f"{rel} has {info.st_size} bytes, more than {max_bytes}: refused")
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise StoreIntegrityError(f"{rel} grew past {max_bytes} bytes while read: refused")
    return StoreFile(rel, data, hashlib.sha256(data).hexdigest())


def read_sidecar(checkpoint: Path, store: Path, sha256: str) -> dict[str, Any] | None:
    """The verified sidecar of a checkpoint, or ``None`` when it has none.

    Raises:
        StoreIntegrityError: the sidecar is unreadable, not a JSON object, or its ``sha256`` is not
            the checkpoint's.
    """
    side = checkpoint.with_suffix(".json")
    if not os.path.lexists(side):
        return None
    raw = read_store_file(side, store, MAX_SIDECAR_BYTES)
    try:
        content = json.loads(raw.data)
    except ValueError as exc:
        raise StoreIntegrityError(f"sidecar {raw.rel} is not valid JSON: {exc}") from None
    if not isinstance(content, dict):
        raise StoreIntegrityError(f"sidecar {raw.rel} is not a JSON object")
    claimed = content.get("sha256")
    if claimed != sha256:
        raise StoreIntegrityError(
            f"checkpoint does not match its sidecar {raw.rel}: sha256 {sha256[:16]}..., the sidecar "
            f"says {str(claimed)[:16]}... (replaced or damaged file)"
        )
    return content


def check_place(rel: str, model_id: str, sidecar: dict[str, Any] | None) -> None:
    """The id a checkpoint carries must match its place in the store and its sidecar.

    Raises:
        StoreIntegrityError: a checkpoint in a data-set folder whose id is not ``<folder>/<stem>``,
            or a sidecar naming another id.
    """
    parts = rel.split("/")
    if len(parts) == 2 and parts[0] in DATASET_FOLDERS:
        place = f"{parts[0]}/{parts[1].removesuffix('.pt')}"
        if model_id != place:
            raise StoreIntegrityError(
                f"{rel} carries the model id {model_id}, but its place in the store is {place}: refused"
            )
    if sidecar is not None and sidecar.get("id", model_id) != model_id:
        raise StoreIntegrityError(
            f"sidecar of {rel} describes {sidecar.get('id')!r}, the checkpoint {model_id}"
        )

"""``python -m mtpgo.training.scrub [STORE]``: strip absolute paths from a model store.

From its sidecars and from its checkpoints' metadata.

Sidecars first (:func:`scrub_sidecars`, checkpoints untouched), then the checkpoints' ``meta``
(:func:`scrub_checkpoints`: weights unchanged, the new ``sha256`` written into the sidecar); default
store: the repository's ``models/store``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mtpgo.training.store import DEFAULT_STORE, scrub_checkpoints, scrub_sidecars


def main(argv: list[str]) -> int:
    """Scrub the store ``argv[0]`` (default: the repository's) and print what was rewritten."""
    store = Path(argv[0]) if argv else DEFAULT_STORE
    for path in scrub_sidecars(store):
        print(f"scrubbed {path.relative_to(store)}")
    for path in scrub_checkpoints(store):
        print(f"scrubbed {path.relative_to(store)} (metadata; weights unchanged)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

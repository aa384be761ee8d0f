"""``python -m mtpgo.training.scrub [STORE]``: strip absolute paths from a model store's sidecars.

The checkpoints, and so the sidecars' ``sha256``, are left as they are (:func:`scrub_sidecars`);
default store: the repository's ``models/store``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mtpgo.training.store import DEFAULT_STORE, scrub_sidecars


def main(argv: list[str]) -> int:
    store = Path(argv[0]) if argv else DEFAULT_STORE
    for path in scrub_sidecars(store):
        print(f"scrubbed {path.relative_to(store)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""``python -m softtrack_cli.stages.tune_free CONFIG``: ``yes`` when ``run`` searches the config's
design (:func:`~softtrack_cli.stages.design_choice.uses_tune`), else ``no``; the Makefile asks it."""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    """Print ``yes`` or ``no``; exit 2 on a bad config (its message on stderr)."""
    from ..config import load_config
    from ..errors import SofttrackError
    from .design_choice import uses_tune

    if len(argv) != 1:
        print("usage: python -m softtrack_cli.stages.tune_free CONFIG", file=sys.stderr)
        return 2
    try:
        config, _ = load_config(Path(argv[0]))
    except SofttrackError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    print("yes" if uses_tune(config) else "no")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

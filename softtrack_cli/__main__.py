"""``python -m softtrack_cli``: the same command line as ``softtrack``."""

from .cli import main

if __name__ == "__main__":
    main()

"""``python -m morphable``: the same program as ``morphable``."""

from morphable.cli import main

main()

"""`python -m collide.cli ARGS`: the `collide` command without the installed script (e.g. `-X importtime`)."""

from __future__ import annotations

from collide.cli import main

if __name__ == "__main__":
    main()

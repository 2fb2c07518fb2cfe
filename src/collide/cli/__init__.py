"""collide's command line. Each command lives in its own module and registers on `app`.

This package is the only place that prints, exits, or reads configuration files.
"""

from __future__ import annotations

# Importing a command module registers its command on `app`.
from collide.cli import analyze as _analyze  # noqa: F401
from collide.cli import calibrate as _calibrate  # noqa: F401
from collide.cli import compare as _compare  # noqa: F401
from collide.cli import info as _info  # noqa: F401
from collide.cli import simulate as _simulate  # noqa: F401
from collide.cli.app import app, main

__all__ = ["app", "main"]

"""collide: replay robot logs through the collision monitors of Haddadin et al. (T-RO 2017)."""

from __future__ import annotations

__version__ = "0.1.0"

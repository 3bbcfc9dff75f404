"""A module imported on first use: ``cv2 = lazy("cv2")`` at the top of a module that needs OpenCV only
in some of its functions, so that importing it (e.g. for a command's options or ``--help``) does not
load OpenCV."""

from __future__ import annotations

import importlib
from typing import Any


class _Lazy:
    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str) -> Any:
        return getattr(importlib.import_module(self._name), attr)


def lazy(name: str) -> Any:
    """Module ``name``, imported when one of its attributes is first read."""
    return _Lazy(name)

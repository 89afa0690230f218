"""lensmotion: turn a lens's image-stabiliser element into a programmable computational-photography device.

Submodules load on first use, so ``import lensmotion`` is quick and ``lensmotion.restoration.richardson_lucy``
works without a separate ``import lensmotion.restoration``.
"""

import importlib
import pkgutil

__version__ = "0.1.0"

#: The public submodules (every module of the package but the CLI), loaded lazily by attribute access (PEP 562).
SUBMODULES = tuple(sorted(name for _, name, _ in pkgutil.iter_modules(__path__)
                          if not name.startswith(("_", "lib")) and name != "cli"))

__all__ = ["__version__", "SUBMODULES"]


def __getattr__(name):
    if name in SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(SUBMODULES))

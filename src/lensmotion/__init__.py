"""lensmotion: turn a lens's image-stabiliser element into a programmable computational-photography device.

Submodules load on first use, so ``import lensmotion`` is quick and ``lensmotion.restoration.richardson_lucy``
works without a separate ``import lensmotion.restoration``.
"""

import importlib

__version__ = "0.1.0"

#: The public submodules, loaded lazily by attribute access (PEP 562).
SUBMODULES = (
    "atomic", "calibrate", "calibration_db", "capture", "demo", "designers", "device", "emulator", "firmware", "hil",
    "image_io", "invariance", "lens_model", "link", "paths", "pid_reference", "plots", "program", "protocol", "psf",
    "reproduce", "restoration", "scenes", "seeding", "sensor", "sweep", "tasks", "units",
)

__all__ = ["__version__", "SUBMODULES"]


def __getattr__(name):
    if name in SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(SUBMODULES))

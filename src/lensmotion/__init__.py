"""lensmotion: turn a lens's image-stabiliser element into a programmable computational-photography device."""

__version__ = "0.1.0"

__all__ = ["__version__"]

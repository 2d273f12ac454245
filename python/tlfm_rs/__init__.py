"""tlfm-rs: adaptive control of two-link flexible manipulators."""
from tlfm_rs._core import __version__

__all__ = ["__version__"]

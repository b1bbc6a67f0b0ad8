"""The package version (layer 0: any module may import it)."""

__version__ = "0.1.0"

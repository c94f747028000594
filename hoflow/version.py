"""The package version, in a module of its own so any layer can name it without importing
the package root (whose lazy ``Pipeline`` sits on top of everything)."""

__version__ = "0.1.0"

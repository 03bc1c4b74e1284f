"""The embrun version, in a module of its own so that any module can read it without
importing the package's entry points (embrun/__init__.py)."""

__version__ = "0.1.0"

"""pspm's version, apart from the package's facade (``pspm/__init__.py``) so that any layer can
read it without importing the public API.  May import nothing of pspm."""
__version__ = "0.1.0"

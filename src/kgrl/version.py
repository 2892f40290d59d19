"""kgrl's version, apart from the package's ``__init__`` so that any module can read it without
importing the public API (which imports the knowledge, policies and loading modules)."""

__version__ = "0.1.0"

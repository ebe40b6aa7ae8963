"""kneejax's version (the package's ``__version__``; recorded beside batch outputs)."""

__version__ = "0.1.0"

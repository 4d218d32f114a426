"""handdb: the command line and configuration (the libraries live in the sibling packages)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("handdb")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+src"

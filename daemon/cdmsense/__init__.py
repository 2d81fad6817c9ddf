"""CDMSense: acquisition daemon and dashboard for shape sensing with sliding flex sensors."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("cdmsense")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

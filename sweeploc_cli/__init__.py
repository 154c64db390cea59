"""SweepLoc: indoor localization from a camera sweep and the phone's compass."""

__version__ = "0.1.0"

from sweeploc_cli.core.hookspecs import hookimpl  # noqa: E402  - what a plugin module decorates its hooks with

__all__ = ["__version__", "hookimpl"]

"""SweepLoc: indoor localization from a camera sweep and the phone's compass."""

__version__ = "0.1.0"

"""Ground control station for quadrotors flying NDI with live FTR model identification."""

__version__ = "0.1.0"

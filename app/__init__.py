"""PitWatch: catch cross-border and illegal open-pit mining from tower cameras."""

__version__ = "0.1.0"

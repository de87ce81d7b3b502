"""icpg: the command line and the robot-side client of the integrated programmable CPG service."""

__version__ = "0.1.0"

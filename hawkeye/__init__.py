"""hawkeye: a badminton Hawk-Eye for two ordinary cameras, on a CPU."""

__version__ = "0.1.0"

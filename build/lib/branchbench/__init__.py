"""branchbench: force-aware branch manipulation experiments in simulation."""

__version__ = "0.1.0"

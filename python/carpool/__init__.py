"""carpool: batch-rollout RL environments for lateral vehicle dynamics."""

__version__ = "0.1.0"

__all__ = ["__version__"]

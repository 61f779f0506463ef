"""Learning on the bench: navigation environments and policies, detector data and training."""

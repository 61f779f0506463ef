"""Navigation learning: the paper's environment, Layered-RSAC and its baselines, evaluation and export."""

"""The bench's scenario files (`hil bench list`): the paper's experiments and the fault scenarios."""

"""bench: the experiments (transfer, align accuracy, speed, sampler) and their reports."""

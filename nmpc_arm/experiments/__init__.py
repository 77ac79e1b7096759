"""The paper's experiments on the simulated arm: step series, multi-joint step, repeatability,
pick-and-place, the decoupled-vs-coupled comparison and the solve-time bench (docs/experiments.md)."""

"""Training a registered algorithm on a robomimic HDF5 into robomimic checkpoints:
`train(...)` (the loop), its data, observations, lr schedule and the `Trainer` an
algorithm gives the loop."""

from dexdash.policy.train.loop import TrainResult, train

__all__ = ["TrainResult", "train"]

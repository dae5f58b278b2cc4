"""Experiment trackers a run is logged to (`--log_to`): TensorBoard, MLflow, W&B.

`Tracker` is what each destination's module does with a run (`RunRecord`) or a sweep
(`SweepRecord`); `log_run` and `log_sweep` open the destinations, log, and close them. Each
library is imported only by its own module, when a destination of its kind is opened.
"""

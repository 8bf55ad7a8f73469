"""What a config runs: the config and its checks, pretraining, tuning, the training run,
evaluation, sweeps."""

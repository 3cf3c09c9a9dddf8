"""tracker: the latent particle filter, pose output, metrics and the ``volpose`` command line."""

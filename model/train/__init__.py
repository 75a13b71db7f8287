"""Training: the loss and its assigner, the loop and its parts, resumable state, experiments."""

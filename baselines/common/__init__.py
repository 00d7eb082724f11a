"""What the learned baselines share: networks, storage, the Lagrange multiplier, the training loop."""

"""Training engine: train(config, key), vmapped over trials, and its driver."""

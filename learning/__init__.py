"""Training of the CNN head detector: randomized scenes, datasets, the training loop."""

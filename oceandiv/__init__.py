"""oceandiv: diffusion-augmented TorchRL framework for robust AUV control."""

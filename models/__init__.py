"""Dance models: PyTorch training code (train-time only) and the shipped ONNX step graphs."""

"""GEECO policies: data loading, models, training and ONNX export (see models/README.md)."""

__version__ = "0.1.0"

"""Learnable scene representations: BARF's coarse-to-fine encoding, MLP fields, feature grids."""

from .encoding import CoarseToFineEncoding, c2f_weights, positional_encoding
from .fields import FeatureGrid, GridField, NeuralField
from .image_fields import ImageGridField, ImageMLP

__all__ = [
    "c2f_weights",
    "positional_encoding",
    "CoarseToFineEncoding",
    "NeuralField",
    "ImageMLP",
    "FeatureGrid",
    "GridField",
    "ImageGridField",
]

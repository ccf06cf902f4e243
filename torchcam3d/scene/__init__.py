"""Learnable scene representations: BARF's coarse-to-fine encoding, MLP fields, feature grids."""

from .encoding import CoarseToFineEncoding, c2f_weights, positional_encoding
from .fields import FeatureGrid, GridField, ImageGridField, ImageMLP, NeuralField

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

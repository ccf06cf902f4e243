"""Learnable scene representations: BARF's coarse-to-fine encoding, MLP fields, feature grids,
Gaussian clouds."""

from .encoding import CoarseToFineEncoding, c2f_weights, positional_encoding
from .fields import FeatureGrid, GridField, NDCField, NeuralField
from .gaussians import GaussianCloud, carve_visual_hull, foreground_masks
from .image_fields import ImageGridField, ImageMLP

__all__ = [
    "c2f_weights",
    "positional_encoding",
    "CoarseToFineEncoding",
    "NeuralField",
    "ImageMLP",
    "FeatureGrid",
    "GridField",
    "NDCField",
    "ImageGridField",
    "GaussianCloud",
    "carve_visual_hull",
    "foreground_masks",
]

"""Rebuild ``tests/data/colmap_fern``: COLMAP's own reconstruction of the bundled fern photos.

COLMAP (through pycolmap) extracts SIFT features (at most 1500 per image) from the twenty
504x378 fern photos in ``torchcam3d/data/llff_fern/images_8``, matches them exhaustively and
runs its incremental mapper with one shared SIMPLE_RADIAL camera. The binary model it writes
(``cameras.bin``, ``images.bin``, ``points3D.bin``, and the ``rigs.bin`` / ``frames.bin`` of
COLMAP 3.12 and later) is the real-world model the COLMAP reader is tested on.

Usage: ``python scripts/make_fern_colmap.py [OUT]`` (needs ``pip install pycolmap``).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import pycolmap

ROOT = Path(__file__).resolve().parents[1]
IMAGES = ROOT / "torchcam3d" / "data" / "llff_fern" / "images_8"


def main(out: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        database = Path(tmp) / "database.db"
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = 1500
        extraction.num_threads = 1
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        pycolmap.extract_features(database, IMAGES, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction)
        pycolmap.match_exhaustive(database)
        models = pycolmap.incremental_mapping(database, IMAGES, Path(tmp))
        best = max(models.values(), key=lambda m: m.num_reg_images())
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        best.write_binary(out)
        print(best.summary())


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "tests" / "data" / "colmap_fern")

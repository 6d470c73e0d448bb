#!/usr/bin/env python3
"""A picture of independent-simulator frames with the truth and the model's detection.

Usage: montage.py --data DIR --pred DIR --out PNG NAME...

For each frame NAME (e.g. PM003_0000) of the dataset DIR (written by independent_sim.py) it
draws the truth contours, aorta red, SMA green, IVC blue, and the model's detected component,
yellow, read from PRED/NAME.png (the mask `aorta perception infer --out` writes), then tiles
the frames side by side, each twice its size. Run it with the venv ./independent-sim creates.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image


def contour(mask: np.ndarray) -> np.ndarray:
    """The mask's pixels with a 4-neighbour outside it."""
    inner = np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) & np.roll(mask, -1, 1)
    return mask & ~inner


def tile(data: Path, pred: Path, name: str) -> np.ndarray:
    """One frame with its contours, as RGB."""
    frame = np.array(Image.open(data / "test" / f"{name}.png").convert("L"))
    rgb = np.repeat(frame[:, :, None], 3, axis=2)
    layers = [
        (data / "test" / f"{name}.mask.png", (255, 40, 40)),
        (data / "test" / f"{name}.sma.png", (40, 255, 40)),
        (data / "test" / f"{name}.ivc.png", (60, 140, 255)),
        (pred / f"{name}.png", (255, 230, 0)),
    ]
    for path, colour in layers:
        if path.exists():
            rgb[contour(np.array(Image.open(path).convert("L")) >= 128)] = colour
    return np.kron(rgb, np.ones((2, 2, 1), dtype=np.uint8))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--pred", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("names", nargs="+")
    args = ap.parse_args(argv)
    tiles = [tile(args.data, args.pred, n) for n in args.names]
    Image.fromarray(np.concatenate(tiles, axis=1)).save(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

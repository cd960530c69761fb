#!/usr/bin/env python3
"""Writes the default photograph set for `motiongs synth --photos DIR`.

The images are photographs that scikit-image ships in its wheel (`skimage.data`, no download),
each CC0, public domain or of no known copyright restrictions by its docstring (listed below and written to DIR/SOURCES.txt). The
file names carry the surface prefix `motiongs synth --photos` reads: four wall images (one per
wall), the floor, the ceiling and four object images. Grey photographs are tinted (a per-channel
gain), colour ones are written as they are; nothing is resized, so at the default 4 mm per
pixel a 512-pixel photograph spans about 2 m of surface.

Usage: python3 tools/photo_set.py DIR     (needs `pip install scikit-image`)
"""

import sys
from pathlib import Path

import numpy as np

try:
    import skimage
    from skimage import data, io
except ImportError:
    sys.exit("photo_set.py needs scikit-image: pip install scikit-image")

# (file name, skimage.data function, RGB gain for a grey image or None, crop or None, licence)
SET = [
    ("wall-0-coffee.png", "coffee", None, None, "CC0 (photographer Rachel Michetti)"),
    ("wall-1-chelsea.png", "chelsea", None, None, "CC0 (photographer Stefan van der Walt)"),
    ("wall-2-astronaut.png", "astronaut", None, None, "public domain (NASA)"),
    ("wall-3-rocket.png", "rocket", None, None, "public domain (SpaceX)"),
    ("floor-gravel.png", "gravel", (1.0, 0.86, 0.68), None, "CC0 (CC0Textures Gravel04)"),
    ("ceiling-brick.png", "brick", (0.95, 0.93, 0.9), None, "CC0 (CC0Textures Bricks25)"),
    ("object-0-hubble.png", "hubble_deep_field", None, None, "public domain (NASA)"),
    ("object-1-ihc.png", "immunohistochemistry", None, None, "no known copyright restrictions (CMMI, by its docstring)"),
    ("object-2-grass.png", "grass", (0.55, 0.85, 0.4), None, "CC0 (DeviantArt linolafett Grass-01)"),
    ("object-3-retina.png", "retina", None, (450, 450, 512, 512), "CC0 (Mikael Haggstrom, Wikimedia)"),
]


def image(name, gain, crop):
    img = getattr(data, name)()
    if crop is not None:
        y, x, h, w = crop
        img = img[y : y + h, x : x + w]
    if img.ndim == 2:
        img = np.clip(img[..., None].astype(np.float64) * np.array(gain), 0, 255).astype(np.uint8)
    return img[..., :3]


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"Photographs for motiongs synth --photos, from scikit-image {skimage.__version__} (skimage.data)."]
    for file, name, gain, crop, licence in SET:
        img = image(name, gain, crop)
        io.imsave(out / file, img, check_contrast=False)
        lines.append(f"{file}: skimage.data.{name}(), {img.shape[1]}x{img.shape[0]}"
                     f"{', tinted' if gain else ''}{', cropped' if crop else ''}; {licence}")
    (out / "SOURCES.txt").write_text("\n".join(lines) + "\n")
    print(f"wrote {len(SET)} photographs to {out}")


if __name__ == "__main__":
    main()

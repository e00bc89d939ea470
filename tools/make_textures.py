"""Write the procedural textures of the shipped mechanisms (``obik_vision/data/scenes/textures/``;
deterministic, seeded).

Bodies get overlapping random rectangles in high-contrast tones of their base hue, so that every
face of every link carries dense, distinct, non-repeating corners for ORB detection and KLT
tracking; the table a calmer collage of shapes. Run once; the PNGs are committed:

    python tools/make_textures.py
"""

from __future__ import annotations

import cv2
import numpy as np

from obik_vision.resources import TEXTURES_DIR

# name -> base colour (RGB) of the collage
TEXTURES = {
    "base": (90, 90, 100),
    "link_red": (200, 60, 50),
    "link_green": (60, 170, 70),
    "link_blue": (50, 90, 200),
    "link_yellow": (210, 180, 40),
    "link_purple": (140, 70, 170),
    "link_cyan": (40, 170, 180),
    "table": (150, 130, 100),
}


def collage(
    base_rgb: tuple[int, int, int],
    rng: np.random.Generator,
    size: int = 512,
    shapes: int = 700,
    tones: tuple[float, float] = (0.25, 1.6),
) -> np.ndarray:
    """Return a (size, size, 3) uint8 RGB collage of random shapes around ``base_rgb``.

    At the scenes' ``texrepeat="2 2"`` with ``texuniform`` one texel is about 1 mm, so the
    shapes (10 to 40 texels) are 1 to 4 cm: 4 to 16 px at 640x480 from 1.5 m.
    """
    img = np.empty((size, size, 3), np.uint8)
    img[:] = base_rgb
    base = np.asarray(base_rgb, float)
    for _ in range(shapes):
        scale = rng.choice([10, 20, 40])
        c = rng.integers(0, size, 2)
        tone = rng.uniform(*tones)
        colour = np.clip(base * tone + rng.normal(0, 40, 3), 0, 255)
        colour = tuple(int(v) for v in colour)
        kind = rng.integers(0, 3)
        if kind == 0:
            wh = rng.integers(scale // 2, scale + 1, 2)
            cv2.rectangle(img, tuple(int(v) for v in c), tuple(int(v) for v in c + wh), colour, -1)
        elif kind == 1:
            cv2.circle(img, tuple(int(v) for v in c), int(scale // 2), colour, -1, cv2.LINE_AA)
        else:
            pts = (c + rng.integers(-scale, scale + 1, (3, 2))).astype(np.int32)
            cv2.fillConvexPoly(img, pts, colour, cv2.LINE_AA)
    return img


def random_blocks(base_rgb: tuple[int, int, int], rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Overlapping rectangles of random sizes (6 to 30 texels) in high-contrast tones of ``base_rgb``.

    At 1 mm a texel that is 2.5 to 13 px from 1.5 m at 640x480: corners everywhere, at random
    places and scales, so no patch repeats (a regular grid lets KLT slip by one cell while a link
    turns, and gives ORB look-alikes).
    """
    base = np.asarray(base_rgb, float)
    palette = np.clip(np.stack([base * 0.3, base * 0.7, base * 1.2 + 40, [25, 25, 25], [230, 230, 230]]), 0, 255)
    img = np.empty((size, size, 3), np.uint8)
    img[:] = palette[1].astype(np.uint8)
    for _ in range(2500):
        w, h = rng.integers(6, 31, 2)
        x, y = rng.integers(-10, size, 2)
        colour = tuple(int(v) for v in palette[rng.integers(0, len(palette))])
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), colour, -1)
    return img


def main() -> None:
    TEXTURES_DIR.mkdir(parents=True, exist_ok=True)
    for k, (name, rgb) in enumerate(TEXTURES.items()):
        rng = np.random.default_rng(1000 + k)
        # The table is background: a calm collage, so that link silhouettes stand out against it;
        # the bodies carry dense random grids.
        img = collage(rgb, rng, shapes=250, tones=(0.7, 1.3)) if name == "table" else random_blocks(rgb, rng)
        cv2.imwrite(str(TEXTURES_DIR / f"{name}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        print(TEXTURES_DIR / f"{name}.png")


if __name__ == "__main__":
    main()

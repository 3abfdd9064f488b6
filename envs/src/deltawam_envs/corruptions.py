"""Image corruptions of the ``noise`` perturbation: the five of LIBERO-Plus's "Sensor Noise" category.

LIBERO-Plus (``libero/libero/envs/env_wrapper.py``) corrupts the agentview image of every observation with one of
motion blur, Gaussian blur, zoom blur, fog or glass blur (the ImageNet-C corruptions), each at one of ten levels. Here
``severity`` in [0, 1] scales each corruption's parameters linearly from none (0) to LIBERO-Plus's strongest level (1).
Lengths in pixels are those of a 256-pixel image and scale with the resolution, so a severity means the same at every
resolution. Differences: OpenCV and NumPy instead of ImageMagick and scikit-image; the fog map is octaves of upsampled
noise (LIBERO-Plus: a diamond-square plasma fractal); glass blur displaces every pixel at once, by fractions of a pixel
too (LIBERO-Plus swaps whole pixels one by one in a Python loop); the random parts (blur angle, fog map, displacements)
come from the generator passed in instead of NumPy's global one.
"""

import cv2
import numpy as np

REFERENCE_RESOLUTION = 256  # the resolution the pixel lengths below are given at


def corrupt(image: np.ndarray, kind: str, severity: float, rng) -> np.ndarray:
    """`image` (H, W, 3) uint8 corrupted by `kind` at `severity`; severity 0 returns it unchanged."""
    if severity == 0:
        return image
    px = image.shape[0] / REFERENCE_RESOLUTION * severity  # pixels per reference pixel, times severity
    x = image.astype(np.float32) / 255.0
    out = _CORRUPTIONS[kind](x, severity, px, rng)
    return (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _motion_blur(x, s, px, rng):
    # ImageMagick's motion blur: a one-sided line of Gaussian weights (radius 35, sigma 20 at the strongest level).
    radius, sigma = max(1, round(35 * px)), max(0.5, 20 * px)
    angle = np.deg2rad(rng.uniform(-45, 45))
    kernel = np.zeros((2 * radius + 1, 2 * radius + 1), np.float32)
    for t in range(radius + 1):
        kernel[round(radius + t * np.sin(angle)), round(radius + t * np.cos(angle))] += np.exp(-(t**2) / (2 * sigma**2))
    return cv2.filter2D(x, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)


def _gaussian_blur(x, s, px, rng):
    return cv2.GaussianBlur(x, (0, 0), max(0.3, 10 * px), borderType=cv2.BORDER_REFLECT)


def _zoom_blur(x, s, px, rng):
    # The mean of the image and its centre zoomed by 1, 1.01, ... up to 1.55 at the strongest level.
    h, w = x.shape[:2]
    zooms = np.arange(1.0, 1.0 + 0.55 * s + 1e-9, 0.01)
    out = x.copy()
    for z in zooms:
        ch, cw = max(1, round(h / z)), max(1, round(w / z))
        top, left = (h - ch) // 2, (w - cw) // 2
        out += cv2.resize(x[top : top + ch, left : left + cw], (w, h), interpolation=cv2.INTER_LINEAR)
    return out / (len(zooms) + 1)


def _fog(x, s, px, rng):
    # Brightness added by a fractal map (strength 0.5 .. 5, roughness decay 3 .. 1.3 over the ten levels), then the
    # image rescaled to keep its maximum: the ImageNet-C fog.
    strength, decay = 5.0 * s, 3.2 - 1.9 * s
    h, w = x.shape[:2]
    fractal = np.zeros((h, w), np.float32)
    size, amplitude = 2, 1.0
    while size <= 2 * max(h, w):
        grid = rng.uniform(-1, 1, (size, size)).astype(np.float32)
        fractal += amplitude * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        size, amplitude = size * 2, amplitude / decay
    fractal = (fractal - fractal.min()) / max(float(np.ptp(fractal)), 1e-6)
    peak = x.max()
    return (x + strength * fractal[..., None]) * peak / (peak + strength)


def _glass_blur(x, s, px, rng):
    # Blur, displace every pixel by up to `delta` (5 at the strongest level) `iterations` times, blur again.
    sigma, delta, iterations = max(0.3, 2.5 * px), 5 * px, max(1, round(3 - 2 * s))
    h, w = x.shape[:2]
    out = cv2.GaussianBlur(x, (0, 0), sigma)
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(iterations):
        dy, dx = rng.uniform(-delta, delta, size=(2, h, w)).astype(np.float32)
        out = cv2.remap(out, cols + dx, rows + dy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return cv2.GaussianBlur(out, (0, 0), sigma)


_CORRUPTIONS = {
    "motion_blur": _motion_blur,
    "gaussian_blur": _gaussian_blur,
    "zoom_blur": _zoom_blur,
    "fog": _fog,
    "glass_blur": _glass_blur,
}
KINDS = tuple(_CORRUPTIONS)

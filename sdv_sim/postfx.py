"""Camera effects of the weather that TinyRenderer cannot do: tint, fog, rain streaks.

Applied to the RGB frame only; depth and segmentation stay ground truth.
"""

from __future__ import annotations

import numpy as np

from .weather import Weather


def apply_weather(rgb: np.ndarray, depth: np.ndarray, weather: Weather, frame: int, seed: int) -> np.ndarray:
    """Float RGB (H, W, 3) in, uint8 out."""
    out = rgb * (np.array(weather.tint, np.float32) * weather.brightness)
    if weather.fog_distance_m > 0:
        f = 1.0 - np.exp(-depth / weather.fog_distance_m)
        out = out * (1 - f[..., None]) + np.array(weather.fog_rgb, np.float32) * f[..., None]
    if weather.rain > 0:
        h, w = depth.shape
        rng = np.random.default_rng([seed, frame])
        n = int(weather.rain * h * w / 250)
        ys = rng.integers(0, h, n)
        xs = rng.integers(0, w, n)
        length = max(2, h // 25)
        for k in range(length):
            yy = np.clip(ys + k, 0, h - 1)
            xx = np.clip(xs + k // 3, 0, w - 1)
            out[yy, xx] = out[yy, xx] * 0.6 + 0.4 * 210.0
    return np.clip(out, 0, 255).astype(np.uint8)

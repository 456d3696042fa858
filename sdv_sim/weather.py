"""Weather and lighting presets, split into training and held-out sets.

A preset changes everything a camera would notice: sky, sun direction and colour, how
much ambient light there is, how wet (dark) the asphalt looks, fog by distance and rain
streaks. The split mirrors the CARLA benchmark habit of testing on weathers never seen
in training, so generalisation to weather can be measured, not assumed.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Weather:
    name: str
    sky_rgb: tuple[int, int, int]
    light_direction: tuple[float, float, float]  # towards the sun, world frame
    light_color: tuple[float, float, float]
    ambient: float  # TinyRenderer ambient coefficient
    diffuse: float
    tint: tuple[float, float, float]  # multiplies the whole frame (colour of the light)
    brightness: float
    wetness: float  # 0 dry .. 1 soaked: darkens and blues the road surface
    fog_distance_m: float  # e-folding distance of fog; 0 = no fog
    fog_rgb: tuple[int, int, int]
    rain: float  # 0 .. 1 density of rain streaks


PRESETS: dict[str, Weather] = {
    w.name: w
    for w in (
        Weather(
            "clear_noon",
            (135, 190, 235),
            (0.3, 0.4, 1.0),
            (1.0, 1.0, 1.0),
            0.6,
            0.5,
            (1.0, 1.0, 1.0),
            1.0,
            0.0,
            0.0,
            (200, 200, 200),
            0.0,
        ),
        Weather(
            "cloudy_noon",
            (172, 178, 186),
            (0.0, 0.1, 1.0),
            (0.9, 0.9, 0.95),
            0.8,
            0.25,
            (0.95, 0.97, 1.0),
            0.92,
            0.0,
            0.0,
            (190, 192, 196),
            0.0,
        ),
        Weather(
            "wet_noon",
            (150, 165, 180),
            (0.2, 0.5, 1.0),
            (0.95, 0.95, 1.0),
            0.7,
            0.4,
            (0.95, 0.97, 1.02),
            0.9,
            0.8,
            0.0,
            (180, 185, 190),
            0.0,
        ),
        Weather(
            "clear_sunset",
            (235, 160, 110),
            (-1.0, 0.3, 0.25),
            (1.0, 0.75, 0.55),
            0.45,
            0.6,
            (1.08, 0.9, 0.78),
            0.85,
            0.0,
            0.0,
            (220, 170, 140),
            0.0,
        ),
        # Held out: never used for training data.
        Weather(
            "rainy_sunset",
            (120, 100, 100),
            (-1.0, -0.3, 0.3),
            (0.9, 0.7, 0.6),
            0.5,
            0.4,
            (0.95, 0.85, 0.8),
            0.7,
            1.0,
            90.0,
            (120, 105, 105),
            0.6,
        ),
        Weather(
            "foggy_morning",
            (200, 205, 210),
            (0.8, 0.2, 0.5),
            (0.95, 0.95, 0.9),
            0.75,
            0.3,
            (1.0, 1.0, 1.0),
            0.95,
            0.3,
            45.0,
            (205, 208, 212),
            0.0,
        ),
    )
}

TRAIN_WEATHERS: tuple[str, ...] = ("clear_noon", "cloudy_noon", "wet_noon", "clear_sunset")
HELDOUT_WEATHERS: tuple[str, ...] = ("rainy_sunset", "foggy_morning")


def get_weather(name: str) -> Weather:
    """Look a preset up by name, with an error that lists the choices."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown weather {name!r}; choose one of {', '.join(PRESETS)}") from None

"""Steering noise for recovery data (Codevilla et al., 2018).

Triangular perturbations: the offset ramps up and back down over 0.5-2.5 s, with a peak
scaled down with speed (a flick at 50 km/h is a crash, at 10 km/h a wobble). The car
executes the noisy command; the dataset labels the expert's clean one, so a learned
policy sees how to get back into its lane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SteeringNoise:
    rng: np.random.Generator
    enabled: bool = True
    mean_interval_s: float = 6.0
    duration_s: tuple[float, float] = (0.5, 2.5)
    peak: tuple[float, float] = (0.12, 0.35)
    _t_next: float = -1.0
    _start: float = 0.0
    _dur: float = 0.0
    _amp: float = 0.0

    def __call__(self, t: float, speed: float) -> float:
        """The steering offset to add at time t."""
        if not self.enabled:
            return 0.0
        if self._t_next < 0:
            self._t_next = t + float(self.rng.exponential(self.mean_interval_s))
        if t >= self._t_next and self._dur == 0.0:
            self._start = t
            self._dur = float(self.rng.uniform(*self.duration_s))
            self._amp = float(self.rng.uniform(*self.peak)) * float(self.rng.choice([-1.0, 1.0]))
        if self._dur > 0.0:
            phase = (t - self._start) / self._dur
            if phase >= 1.0:
                self._dur = 0.0
                self._t_next = t + float(self.rng.exponential(self.mean_interval_s))
                return 0.0
            tri = 1.0 - abs(2.0 * phase - 1.0)
            return self._amp * tri / (1.0 + max(speed, 0.0) / 6.0)
        return 0.0

    @property
    def active(self) -> bool:
        return self._dur > 0.0

"""The scattering medium: what ``--sigma-s``, ``--sigma-a``, ``--g`` and ``--intensity`` say,
checked once (a bad value is one line, before any work)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...errors import SlicemapError

#: |g| must stay below this: at |g| = 1 the Henyey-Greenstein lobe is a delta.
MAX_ABS_G = 0.99

#: Named media for ``--medium``: sigma_s and sigma_a (R G B, per world unit for an object about
#: a metre across) and g. Wax scatters forward and absorbs blue, jade absorbs red and blue,
#: milk scatters almost without absorbing.
PRESETS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], float]] = {
    "wax": ((40.0, 34.0, 25.0), (0.5, 4.0, 16.0), 0.5),
    "jade": ((20.0, 34.0, 22.0), (12.0, 1.5, 9.0), 0.3),
    "milk": ((60.0, 62.0, 66.0), (0.1, 0.2, 0.6), 0.1),
}


def rgb(values: Sequence[float], what: str) -> tuple[float, float, float]:
    """Three finite non-negative numbers (R G B), or a ``SlicemapError`` naming ``what``."""
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (3,) or not np.all(np.isfinite(array)) or np.any(array < 0):
        raise SlicemapError(f"{what} needs three finite non-negative numbers (R G B), got {list(values)}")
    return float(array[0]), float(array[1]), float(array[2])


@dataclass(frozen=True)
class Medium:
    """Coefficients per world unit and per colour channel, and the phase function.

    Attributes
    ----------
    sigma_s, sigma_a : (3,) float
        Scattering and absorption; extinction ``sigma_t = sigma_s + sigma_a``.
    g : float
        Henyey-Greenstein asymmetry in (-MAX_ABS_G, MAX_ABS_G): > 0 forward, < 0 back.
    intensity : float
        The light's irradiance, 1 lighting a white diffuse face turned to it to full white
        (``shadow``'s shading), so the medium sees pi * intensity.
    """

    sigma_s: tuple[float, float, float]
    sigma_a: tuple[float, float, float]
    g: float = 0.0
    intensity: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_s", rgb(self.sigma_s, "--sigma-s"))
        object.__setattr__(self, "sigma_a", rgb(self.sigma_a, "--sigma-a"))
        if not (math.isfinite(self.g) and abs(self.g) <= MAX_ABS_G):
            raise SlicemapError(f"--g must be in -{MAX_ABS_G}..{MAX_ABS_G} (Henyey-Greenstein), got {self.g}")
        if not (math.isfinite(self.intensity) and self.intensity >= 0):
            raise SlicemapError(f"--intensity must be a finite number >= 0, got {self.intensity}")

    @property
    def sigma_t(self) -> tuple[float, float, float]:
        return tuple(s + a for s, a in zip(self.sigma_s, self.sigma_a))  # type: ignore[return-value]

    @classmethod
    def preset(cls, name: str, intensity: float = 1.0) -> "Medium":
        if name not in PRESETS:
            raise SlicemapError(f"unknown medium {name!r} (known: {', '.join(PRESETS)})")
        sigma_s, sigma_a, g = PRESETS[name]
        return cls(sigma_s, sigma_a, g, intensity)

    def to_metadata(self) -> dict[str, object]:
        return {"sigma_s": list(self.sigma_s), "sigma_a": list(self.sigma_a), "g": self.g,
                "intensity": self.intensity}

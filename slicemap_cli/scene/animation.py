"""glTF 2.0 animations: samplers and channels read from the JSON, evaluated at a time.

An ``Animation`` holds its channels (node, path, sampler) and samplers (keyframe times, values,
interpolation). ``Animation.node_values(t)`` gives, for every animated node, the values its
channels take at ``t`` seconds (glTF 2.0 spec 3.11 and appendix C):

- times before the first keyframe take the first value, after the last the last;
- STEP: the value of the last keyframe at or before ``t``;
- LINEAR: linear interpolation, rotations by spherical linear interpolation along the shorter
  arc (the second quaternion negated when the dot product is negative), then normalised;
- CUBICSPLINE: each keyframe holds (in-tangent a, value v, out-tangent b); between keyframes
  k and k+1, with td = t[k+1] - t[k] and s = (t - t[k]) / td,
  p(s) = (2s^3 - 3s^2 + 1) v[k] + td (s^3 - 2s^2 + s) b[k] + (-2s^3 + 3s^2) v[k+1] + td (s^3 - s^2) a[k+1];
  rotations are normalised afterwards.

Normalised integer outputs (rotations, weights) are mapped to floats by the spec's rules.
Malformed animations (a channel aimed at a missing node, times not strictly increasing, output
counts that do not match) are refused with one ``SceneError`` line. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SceneError

PATHS = {"translation": 3, "rotation": 4, "scale": 3, "weights": None}
INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
#: glTF normalised integer component types -> (divisor, signed)
_NORMALISED = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


def denormalise(values: np.ndarray, component_type: int) -> np.ndarray:
    """Normalised integers as float64 (spec 3.11: c / (2^(n-1) - 1) clamped at -1, or c / (2^n - 1))."""
    divisor = _NORMALISED.get(component_type)
    values = np.asarray(values, dtype=np.float64)
    return values if divisor is None else np.maximum(values / divisor, -1.0)


@dataclass
class Sampler:
    """Keyframe times (n,) and values (n, width) (CUBICSPLINE: (n, 3, width): in, value, out)."""

    times: np.ndarray
    values: np.ndarray
    interpolation: str

    def at(self, t: float, rotation: bool) -> np.ndarray:
        """The value at time ``t`` (width,) float64."""
        times, n = self.times, len(self.times)
        cubic = self.interpolation == "CUBICSPLINE"
        value = self.values[:, 1] if cubic else self.values
        if n == 1 or t <= times[0]:
            return _unit(value[0]) if rotation else value[0].copy()
        if t >= times[-1]:
            return _unit(value[-1]) if rotation else value[-1].copy()
        k = int(np.searchsorted(times, t, side="right")) - 1
        if self.interpolation == "STEP":
            return _unit(value[k]) if rotation else value[k].copy()
        td = times[k + 1] - times[k]
        s = (t - times[k]) / td
        if cubic:
            s2, s3 = s * s, s * s * s
            out = ((2 * s3 - 3 * s2 + 1) * value[k] + td * (s3 - 2 * s2 + s) * self.values[k, 2]
                   + (-2 * s3 + 3 * s2) * value[k + 1] + td * (s3 - s2) * self.values[k + 1, 0])
            return _unit(out) if rotation else out
        if rotation:
            return slerp(value[k], value[k + 1], s)
        return (1.0 - s) * value[k] + s * value[k + 1]


def _unit(q: np.ndarray) -> np.ndarray:
    norm = float(np.sqrt(np.dot(q, q)))
    return q / norm if norm > 0 else np.array([0.0, 0.0, 0.0, 1.0])


def slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions along the shorter arc, normalised."""
    a, b = _unit(np.asarray(a, dtype=np.float64)), _unit(np.asarray(b, dtype=np.float64))
    dot = float(np.dot(a, b))
    if dot < 0.0:
        b, dot = -b, -dot
    theta = float(np.arccos(min(dot, 1.0)))
    sin = np.sin(theta)
    if sin < 1e-9:  # the same rotation: nothing to interpolate along
        return _unit((1.0 - s) * a + s * b)
    return _unit((np.sin((1.0 - s) * theta) / sin) * a + (np.sin(s * theta) / sin) * b)


@dataclass
class Channel:
    node: int
    path: str
    sampler: int


@dataclass
class Animation:
    """One glTF animation: its channels and samplers, and the time span they cover."""

    name: str
    channels: list[Channel]
    samplers: list[Sampler | None]
    start: float = 0.0
    end: float = 0.0
    paths: dict[str, int] = field(default_factory=dict)  # channels per target path

    @property
    def duration(self) -> float:
        return self.end - self.start

    def node_values(self, t: float) -> dict[int, dict[str, np.ndarray]]:
        """node -> {path: value at t} for every channel."""
        out: dict[int, dict[str, np.ndarray]] = {}
        for channel in self.channels:
            value = self.samplers[channel.sampler].at(t, channel.path == "rotation")
            out.setdefault(channel.node, {})[channel.path] = value
        return out

    def clamp(self, t: float) -> tuple[float, bool]:
        """``t`` clamped into [start, end], and whether it had to be."""
        clamped = min(max(t, self.start), self.end)
        return clamped, clamped != t


def read_animations(header: dict, accessor, morph_counts: dict[int, int]) -> list[Animation]:
    """Every animation of the file, checked. ``accessor(index) -> (array, componentType)``;
    ``morph_counts``: node -> its mesh's morph target count (for weights channels)."""
    animations = header.get("animations", [])
    if not isinstance(animations, list):
        raise SceneError("'animations' is not a list")
    nodes = header.get("nodes", [])
    return [_read_animation(a, anim, nodes, accessor, morph_counts) for a, anim in enumerate(animations)]


def _read_animation(a: int, anim: dict, nodes: list, accessor, morph_counts: dict[int, int]) -> Animation:
    name = anim.get("name") if isinstance(anim, dict) and isinstance(anim.get("name"), str) else ""
    label = f"animation {a}" + (f" '{name}'" if name else "")
    if not isinstance(anim, dict) or not isinstance(anim.get("channels"), list) or not isinstance(anim.get("samplers"), list):
        raise SceneError(f"{label}: needs lists of channels and samplers")
    raw_samplers = anim["samplers"]
    channels, paths = [], {}
    widths: dict[int, tuple[int, str]] = {}
    for c, ch in enumerate(anim["channels"]):
        target = ch.get("target") if isinstance(ch, dict) else None
        if not isinstance(target, dict):
            raise SceneError(f"{label} channel {c}: no target")
        path, node, sampler = target.get("path"), target.get("node"), ch.get("sampler")
        if path not in PATHS:
            raise SceneError(f"{label} channel {c}: unknown target path {path!r} (known: {', '.join(PATHS)})")
        if not (isinstance(node, int) and 0 <= node < len(nodes)):
            raise SceneError(f"{label} channel {c} targets node {node!r}, which does not exist "
                             f"(the file has {len(nodes)} nodes)")
        if not (isinstance(sampler, int) and 0 <= sampler < len(raw_samplers)):
            raise SceneError(f"{label} channel {c}: sampler {sampler!r} does not exist "
                             f"(the animation has {len(raw_samplers)})")
        if "matrix" in nodes[node]:
            raise SceneError(f"{label} channel {c} animates node {node}, which has a matrix (glTF allows TRS only)")
        width = PATHS[path]
        if path == "weights":
            width = morph_counts.get(node, 0)
            if not width:
                raise SceneError(f"{label} channel {c} animates the morph weights of node {node}, "
                                 "whose mesh has no morph targets")
        widths[sampler] = (width, path)
        channels.append(Channel(node, path, sampler))
        paths[path] = paths.get(path, 0) + 1
    # samplers no channel uses are not read (nothing says what width their values have)
    samplers = [_read_sampler(label, s, raw, accessor, widths[s]) if s in widths else None
                for s, raw in enumerate(raw_samplers)]
    used = [samplers[ch.sampler] for ch in channels]
    # the clip starts at 0 (or at an earlier first keyframe): before its first keyframe a channel holds it
    start = min([0.0] + [float(s.times[0]) for s in used])
    end = max((float(s.times[-1]) for s in used), default=0.0)
    return Animation(name or f"animation{a}", channels, samplers, start, end, paths)


def _read_sampler(label: str, s: int, raw: dict, accessor, width_path: tuple[int, str]) -> Sampler:
    width, path = width_path
    where = f"{label} sampler {s}"
    if not isinstance(raw, dict) or "input" not in raw or "output" not in raw:
        raise SceneError(f"{where}: needs input and output accessors")
    interpolation = raw.get("interpolation", "LINEAR")
    if interpolation not in INTERPOLATIONS:
        raise SceneError(f"{where}: unknown interpolation {interpolation!r} (known: {', '.join(INTERPOLATIONS)})")
    times, _ = accessor(raw["input"])
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    if len(times) == 0:
        raise SceneError(f"{where}: no keyframes")
    if not np.isfinite(times).all():
        raise SceneError(f"{where}: keyframe times are not finite")
    if len(times) > 1 and not (np.diff(times) > 0).all():
        k = int(np.argmax(np.diff(times) <= 0))
        raise SceneError(f"{where}: input times are not strictly increasing "
                         f"(keyframe {k + 1} at {times[k + 1]:g} s after {times[k]:g} s)")
    values, component = accessor(raw["output"])
    values = denormalise(values, component).reshape(-1)
    per_key = 3 if interpolation == "CUBICSPLINE" else 1
    expected = len(times) * per_key * width
    if len(values) != expected:
        raise SceneError(f"{where}: output has {len(values)} values, {len(times)} keyframes of "
                         f"{interpolation} {path or 'values'} need {expected}"
                         + (" (morph target count mismatch?)" if path == "weights" else ""))
    if not np.isfinite(values).all():
        raise SceneError(f"{where}: output values are not finite")
    shape = (len(times), 3, width) if per_key == 3 else (len(times), width)
    return Sampler(times, values.reshape(shape), interpolation)

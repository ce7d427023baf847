"""Supersampling for the effects' pictures: render N = s x s samples per pixel on a camera with s
times the pixels in each direction (the same eye, look-at and field of view, so the samples sit
on an ordered s x s grid inside each pixel), then average each block.

``refract``, ``shadow`` and ``view`` take ``samples`` (``--samples``); 1 is the plain one-ray-per-
pixel picture. Averages are taken in linear light.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..errors import SlicemapError
from .camera import Camera


def samples_side(samples: int) -> int:
    """s for ``samples`` = s x s; ``SlicemapError`` unless it is a positive square (1, 4, 9, 16 ...)."""
    side = math.isqrt(int(samples)) if int(samples) >= 1 else 0
    if side < 1 or side * side != samples:
        raise SlicemapError(f"samples must be a square number of samples per pixel (1, 4, 9, 16 ...), got {samples}")
    return side


def sample_camera(camera: Camera, side: int) -> Camera:
    """``camera`` with ``side`` times the pixels in each direction."""
    if side == 1:
        return camera
    return replace(camera, width=camera.width * side, height=camera.height * side)


def block_mean(array: np.ndarray, side: int) -> np.ndarray:
    """(H*s, W*s, ...) -> (H, W, ...) float64: the mean of each s x s block."""
    if side == 1:
        return np.asarray(array, dtype=np.float64)
    h, w = array.shape[0] // side, array.shape[1] // side
    blocks = np.asarray(array, dtype=np.float64).reshape(h, side, w, side, *array.shape[2:])
    return blocks.mean(axis=(1, 3))


def block_nanmean(array: np.ndarray, side: int) -> np.ndarray:
    """Like ``block_mean``, ignoring NaN samples; NaN where every sample of a block is NaN."""
    if side == 1:
        return np.asarray(array, dtype=np.float64)
    h, w = array.shape[0] // side, array.shape[1] // side
    blocks = np.asarray(array, dtype=np.float64).reshape(h, side, w, side, *array.shape[2:])
    finite = np.isfinite(blocks)
    count = finite.sum(axis=(1, 3))
    total = np.where(finite, blocks, 0.0).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def block_gamma_mean(image: np.ndarray, side: int, gamma: float = 2.2) -> np.ndarray:
    """(H*s, W*s, C) uint8 gamma-encoded -> (H, W, C) uint8: averaged in linear light."""
    if side == 1:
        return image
    linear = (np.asarray(image, dtype=np.float64) / 255.0) ** gamma
    return np.round(255.0 * block_mean(linear, side) ** (1.0 / gamma)).astype(np.uint8)

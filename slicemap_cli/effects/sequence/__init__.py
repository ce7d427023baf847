"""Animated voxelization: a rig's frames on one grid, written one file per frame plus a manifest."""
from .run import FrameTime, SequenceRun, clamp_times, fit_sequence_grid, report, run_sequence, sequence_bounds

__all__ = ["FrameTime", "SequenceRun", "clamp_times", "fit_sequence_grid", "report", "run_sequence", "sequence_bounds"]

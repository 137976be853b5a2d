"""What a command asks the app to redraw: a set of flags, combined with ``|`` (no strings)."""

from __future__ import annotations

import enum


class Redraw(enum.Flag):
    """Parts of the app a command touched; the command thread draws their union once per batch."""

    NONE = 0
    CLOUD = enum.auto()          # the LiDAR cloud (points and colours)
    CLOUD_SIZE = enum.auto()     # the cloud's point size only
    STATIC = enum.auto()         # initial guess / ground truth frusta and the estimate's gizmo
    GUI = enum.auto()            # the Session panel and the run / iteration controls' ranges
    TRACES = enum.auto()         # the Run trace dropdown's options
    SLIDER = enum.auto()         # the Iteration slider's range and value
    POSE = enum.auto()           # T_current changed: gizmo, overlay, result, live score
    POSE_NO_GIZMO = enum.auto()  # as POSE, but the gizmo is already where the user dropped it
    OVERLAY = enum.auto()        # the overlay image
    ITERATION = enum.auto()      # the viewed iteration: its samples, heatmaps and text
    HEATMAPS = enum.auto()       # the heatmap pictures only (the axis pair changed)
    RESULT = enum.auto()         # the Result panel's text
    SCORE = enum.auto()          # the live score (method changed)
    PICKS = enum.auto()          # the Pick points panel (pairs, the PnP result)

    @classmethod
    def everything(cls) -> "Redraw":
        return cls.CLOUD | cls.STATIC | cls.POSE | cls.ITERATION | cls.SLIDER | cls.TRACES | cls.GUI

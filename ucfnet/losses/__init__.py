"""Losses of the paper: stereo smooth-L1 (``stereo``), area-level BCE (``area``), mono SILog (``mono``)."""

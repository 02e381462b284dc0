"""The one training engine: pre-training, area-level network, adaptation, monocular depth.

``engine.train`` is the loop (phases, deterministic data stream, checkpoints and resume, DVCLive
curves, DDP under torchrun); ``stereo``, ``area`` and ``mono`` build the paper's phases on it;
``schedules`` turns validated params sections into steps.
"""

"""Run a checkpoint over stereo pairs (``predictor``) and keep the results (``store``)."""

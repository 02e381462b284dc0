"""Evaluation engines: scoring one checkpoint, sparsification, classical baselines, the stage engine,
report and figures.

The disparity metrics and colour maps they use live one floor lower (:mod:`ucfnet.metrics`,
:mod:`ucfnet.colorize`), so every layer may use them without reaching up into this package.
"""

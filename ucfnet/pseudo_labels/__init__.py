"""Pseudo-labels: the uncertainty filters, the label store of a round (KITTI PNG + Parquet), the round ledger."""

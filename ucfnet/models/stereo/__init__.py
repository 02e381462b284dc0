"""The UCFNet stereo network, split by role: features, cost volumes, aggregation, cascade, refinement, U."""

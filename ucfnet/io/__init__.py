"""Files on disk: atomic writes, strict JSON, Parquet with explicit schemas, checkpoints, checksums."""

"""Application layer: commands and experiments above pureacl, fusion and service."""

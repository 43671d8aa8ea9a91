"""Ray workers: thin wrappers that call ccalib and return plain results (docs/architecture.md#only-the-driver-writes)."""

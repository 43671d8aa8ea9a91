"""Ray workers: thin wrappers that call ccalib and return plain results (DESIGN.md §2)."""

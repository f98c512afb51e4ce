"""Cross-cutting infrastructure: configuration, database, errors, security."""

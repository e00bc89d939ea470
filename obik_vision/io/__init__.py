"""File formats: one module per format, schema-checked on read. Only this package touches disk."""

"""Command-line tools: each parses its arguments, then calls plain library functions."""

"""rerun logging of every stage's results: the only package that imports rerun."""

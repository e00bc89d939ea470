"""Human-readable reports of identification results: Markdown text and matplotlib figures."""

"""Package data: the generated default character (see ATTRIBUTION.md)."""

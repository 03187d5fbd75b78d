"""Matplotlib figures (Agg backend, PNG), one module per pipeline stage."""

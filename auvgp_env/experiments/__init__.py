"""Experiments: the paper's tables, the demo, reports and figures (top of the data flow)."""

"""Visualisation: the only package that imports rerun (rerun logging arrives with the navigator issue)
and the matplotlib figures."""

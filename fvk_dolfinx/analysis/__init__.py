"""Analyses of solved plates: buckling, stable states and all equilibria, defect forces,
error indicators and adaptivity, summaries."""

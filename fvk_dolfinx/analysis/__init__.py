"""Analyses of solved plates: buckling, stable states and all equilibria, defect forces, the
geometric potential on a substrate, error indicators and adaptivity, summaries."""
